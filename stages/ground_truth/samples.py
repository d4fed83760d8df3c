"""Which frames are labelled, at which main times, and which scans each one accumulates.

- `sample: lidar` (default): for each LiDAR scan, the left RGB frame whose mid-exposure time (`t_ns` of the
  synced frame table) is nearest the scan's reference time (the odometry pose time, its latest point), as the
  paper pairs them; a scan farther than `max_pair_gap_ns` from every frame gets none; two scans paired with
  one frame give one sample;
- `sample: every_frame`: every left RGB frame.
The sample time is the frame's own mid-exposure time, never the scan's. A sample whose time, or whose flow
target's (the frame `flow_gap_frames` on), lies outside the trajectory span is left out and counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def nearest_index(sorted_t: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N,) int64 index into non-decreasing `sorted_t` of the element nearest each `t` (ties: the earlier)."""
    sorted_t = np.asarray(sorted_t, np.int64)
    t = np.asarray(t, np.int64)
    if sorted_t.size == 0:
        raise ValueError("nearest_index: no times to choose from")
    if sorted_t.size == 1:
        return np.zeros(t.size, np.int64)
    j = np.clip(np.searchsorted(sorted_t, t), 1, sorted_t.size - 1)
    return np.where(np.abs(sorted_t[j] - t) < np.abs(t - sorted_t[j - 1]), j, j - 1).astype(np.int64)


@dataclass(frozen=True)
class Samples:
    """The labelled frames, in time order: frame (S,) int64 camera frame index; t_ns (S,) int64 mid-exposure;
    flow_frame / flow_t_ns (S,) the flow target frame and its time; lidar_pos (S,) int64 the nearest scan's
    position in the odometry sequence."""

    frame: np.ndarray
    t_ns: np.ndarray
    flow_frame: np.ndarray
    flow_t_ns: np.ndarray
    lidar_pos: np.ndarray

    def __len__(self) -> int:
        return int(self.frame.size)


def choose_samples(rule: str, frame: np.ndarray, frame_t_ns: np.ndarray, scan_t_ns: np.ndarray,
                   span_ns: tuple[int, int], max_pair_gap_ns: int, gap_frames: int) -> tuple[Samples, dict[str, int]]:
    """The samples of `rule` (module docstring) and the counts of what was left out.

    frame, frame_t_ns (F,) the left camera's synced frames (any order); scan_t_ns (N,) the scans' reference times
    (sorted); span_ns the trajectory's [first, last] time."""
    order = np.argsort(frame_t_ns, kind="stable")
    frame, frame_t_ns = np.asarray(frame, np.int64)[order], np.asarray(frame_t_ns, np.int64)[order]
    counts: dict[str, int] = {}
    if rule == "lidar" and frame.size == 0:
        counts["scans_without_frame"] = int(np.asarray(scan_t_ns).size)
        picked = np.zeros(0, np.int64)
    elif rule == "lidar":
        idx = nearest_index(frame_t_ns, scan_t_ns)
        near = np.abs(frame_t_ns[idx] - scan_t_ns) <= max_pair_gap_ns
        counts["scans_without_frame"] = int((~near).sum())
        picked, first = np.unique(idx[near], return_index=True)
        counts["scans_sharing_a_frame"] = int(near.sum() - first.size)
    else:
        picked = np.arange(frame.size)
    by_frame = {int(f): i for i, f in enumerate(frame)}
    target = np.array([by_frame.get(int(frame[i]) + gap_frames, -1) for i in picked], np.int64)
    lo, hi = span_ns
    has_target = target >= 0
    counts["frames_without_flow_target"] = int((~has_target).sum())
    picked, target = picked[has_target], target[has_target]
    t, t_target = frame_t_ns[picked], frame_t_ns[target]
    inside = (t >= lo) & (t <= hi) & (t_target >= lo) & (t_target <= hi)
    counts["frames_outside_trajectory"] = int((~inside).sum())
    picked, target = picked[inside], target[inside]
    t = frame_t_ns[picked]
    return Samples(frame[picked], t, frame[target], frame_t_ns[target],
                   nearest_index(scan_t_ns, t)), counts


def window_positions(center: int, window: int, n_scans: int, body_positions: np.ndarray,
                     sample_position: np.ndarray, max_travel_m: float) -> np.ndarray:
    """Scan positions within `window` of `center` whose body position lies within max_travel_m of the body at the
    sample time (the nearest scan is always kept)."""
    pos = np.arange(max(0, center - window), min(n_scans, center + window + 1))
    near = np.linalg.norm(body_positions[pos] - sample_position, axis=1) <= max_travel_m
    return pos[near | (pos == center)]
