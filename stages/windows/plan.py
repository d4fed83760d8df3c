"""Which windows a sequence yields: frames, pairing, IMU span, split, motion filter, stride (numpy only).

A window is `frames` LiDAR scans `step_scans` scan numbers apart (0.2 s at 10 Hz), each paired with the left RGB
frame nearest its reference time and the event readout nearest that frame; its *slot times* are the RGB frames'
mid-exposure times (the events are read out there, the ego-motion targets are taken there). Its IMU span is
`imu_window_ns` centred on the middle of its first and last slot times.

A window's *footprint* is, per sensor, the range of raw samples it reads: its scans, RGB frames and event
readouts (first to last), and the IMU samples its interpolation reads (the last sample at or before the first grid
time to the first at or after the last). No raw sample feeds windows of two splits, and windows of a
`disjoint_splits` split (val, test) share no sample with each other either. The unit for events is the readout:
a readout's leaky integrators also remember events up to a few tau (44 ms at most) before it, which is not counted.

Candidates are tried in scan order. A candidate whose first slot comes sooner than its split's stride after the
last accepted window of that split, or that shares a sample with an accepted window of its own disjoint split, is
passed over silently (that is sampling); any other candidate that is not accepted is counted under the first
reason it fails (`REJECT_REASONS`; one that shares a sample with a window of another split counts as
`split_boundary`), so a long standstill shows as many rejected candidates, one per scan tried.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

REJECT_REASONS = ("missing_scan", "no_rgb_frame", "no_event_frame", "outside_trajectory", "imu_gap",
                  "split_boundary", "standing_still")


@dataclass(frozen=True)
class PlanInputs:
    """The time bases a plan is made from (all int64 main-clock ns, sorted).

    scan_ids (S,) decode scan numbers, scan_t_ns (S,) their reference times; rgb_frame (R,), rgb_t_ns (R,) the
    left RGB frames and mid-exposure times; event_t_ns (E,) event readout times; imu_t_ns (I,) IMU sample
    times; trajectory_span_ns: [first, last] time the trajectory can be asked at; t_origin_ns: start of block 0.
    """

    scan_ids: np.ndarray
    scan_t_ns: np.ndarray
    rgb_frame: np.ndarray
    rgb_t_ns: np.ndarray
    event_t_ns: np.ndarray
    imu_t_ns: np.ndarray
    trajectory_span_ns: tuple[int, int]
    t_origin_ns: int


@dataclass(frozen=True)
class PlanRules:
    """How windows are made (`WindowsParams` in ns and scan counts); a window may start stride_tolerance_ns
    (half a scan period) before its stride is up, so that scan-time jitter does not skip a whole scan."""

    frames: int
    step_scans: int
    imu_window_ns: int
    imu_samples: int
    imu_max_gap_ns: int
    max_pair_gap_ns: int
    event_max_gap_ns: int
    stride_ns: dict[str, int]
    stride_tolerance_ns: int
    min_speed_mps: float
    split_block_ns: int
    split_cycle: tuple[str, ...]
    disjoint_splits: tuple[str, ...] = ("val", "test")


FOOTPRINT_SENSORS = ("scan", "rgb", "events", "imu")


@dataclass(frozen=True)
class WindowPlan:
    """N accepted windows, F frames each: scans, scan_t_ns, rgb_frame, slot_t_ns (= the RGB frames' times),
    event_index (rows of the event frames table) all (N, F) int64; imu_t0_ns (N,) int64 the first IMU grid time;
    split (N,) str; mean_speed_mps (N,) float64."""

    scans: np.ndarray
    scan_t_ns: np.ndarray
    rgb_frame: np.ndarray
    slot_t_ns: np.ndarray
    event_index: np.ndarray
    imu_t0_ns: np.ndarray
    split: np.ndarray
    mean_speed_mps: np.ndarray

    def __len__(self) -> int:
        return int(self.scans.shape[0])


def nearest_index(sorted_t: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index into `sorted_t` (K,) of the element nearest each of `t` (M,); -1 for every t when K == 0."""
    if sorted_t.size == 0:
        return np.full(t.shape, -1, dtype=np.int64)
    hi = np.clip(np.searchsorted(sorted_t, t), 1, sorted_t.size - 1) if sorted_t.size > 1 else np.zeros_like(t)
    lo = np.maximum(hi - 1, 0)
    pick_hi = np.abs(sorted_t[hi] - t) < np.abs(t - sorted_t[lo])
    return np.where(pick_hi, hi, lo).astype(np.int64)


def step_in_scans(scan_ids: np.ndarray, scan_t_ns: np.ndarray, spacing_s: float) -> int:
    """Scans between two frames of a window: spacing_s over the median scan period, rounded, at least 1."""
    if scan_ids.size < 2:
        return 1
    period_ns = float(np.median(np.diff(scan_t_ns) / np.maximum(np.diff(scan_ids), 1)))
    return max(1, round(spacing_s * 1e9 / period_ns))


def imu_grid_ns(t0_ns: int, samples: int, window_ns: int) -> np.ndarray:
    """(samples,) int64 uniform IMU grid starting at t0_ns, `window_ns / samples` apart."""
    return t0_ns + (np.arange(samples, dtype=np.int64) * window_ns) // samples


def imu_span(first_slot_ns: int, last_slot_ns: int, rules: PlanRules) -> tuple[int, int]:
    """(first, last) IMU grid time (ns) of a window: `imu_window_ns` centred on the middle of its first and last
    slot times."""
    t0 = (first_slot_ns + last_slot_ns) // 2 - rules.imu_window_ns // 2
    return t0, int(imu_grid_ns(t0, rules.imu_samples, rules.imu_window_ns)[-1])


def imu_sample_range(imu_t_ns: np.ndarray, t0_ns: int, t_last_ns: int) -> tuple[int, int]:
    """(lo, hi) indices of the raw IMU samples that linear interpolation onto [t0_ns, t_last_ns] reads: the last
    sample at or before t0_ns to the first at or after t_last_ns (lo < 0 or hi >= len: the span is not covered)."""
    return (int(np.searchsorted(imu_t_ns, t0_ns, side="right")) - 1,
            int(np.searchsorted(imu_t_ns, t_last_ns, side="left")))


def imu_covered(imu_t_ns: np.ndarray, lo: int, hi: int, max_gap_ns: int) -> bool:
    """Whether raw IMU samples lo..hi (`imu_sample_range`) exist and lie at most max_gap_ns apart."""
    if lo < 0 or hi >= imu_t_ns.size:
        return False
    return bool(np.max(np.diff(imu_t_ns[lo:hi + 1])) <= max_gap_ns)


def _shares_samples(lo: np.ndarray, reach: np.ndarray) -> bool:
    """Whether a footprint starting at `lo` (per sensor) overlaps windows that reach up to `reach` (per sensor)."""
    return bool(np.any(lo <= reach))


def _split_of(t_ns: int, inputs: PlanInputs, rules: PlanRules) -> str:
    block = (t_ns - inputs.t_origin_ns) // rules.split_block_ns
    return rules.split_cycle[int(block) % len(rules.split_cycle)]


def plan_windows(inputs: PlanInputs, rules: PlanRules,
                 speed_at: Callable[[np.ndarray], np.ndarray]) -> tuple[WindowPlan, dict[str, int]]:
    """The accepted windows and the rejected candidates per reason (see the module docstring).

    speed_at: (M,) int64 main ns -> (M,) body speed (m/s), asked only inside the trajectory span.
    """
    position = {int(s): i for i, s in enumerate(inputs.scan_ids)}
    offsets = np.arange(rules.frames, dtype=np.int64) * rules.step_scans
    counts = dict.fromkeys(REJECT_REASONS, 0)
    next_allowed = dict.fromkeys(rules.split_cycle, np.iinfo(np.int64).min)
    # per split, the last raw sample (per FOOTPRINT_SENSORS) any accepted window of that split reads
    reach = {split: np.full(len(FOOTPRINT_SENSORS), np.iinfo(np.int64).min) for split in rules.split_cycle}
    rows: list[tuple[Any, ...]] = []
    for first in inputs.scan_ids:
        pos = [position.get(int(first + o), -1) for o in offsets]
        scan_t = inputs.scan_t_ns[np.maximum(pos, 0)]
        rgb_i = nearest_index(inputs.rgb_t_ns, scan_t)
        slot_t = inputs.rgb_t_ns[np.maximum(rgb_i, 0)] if rgb_i[0] >= 0 else scan_t
        t0, t_last = imu_span(int(slot_t[0]), int(slot_t[-1]), rules)
        split = _split_of(t0, inputs, rules)
        if int(slot_t[0]) < next_allowed[split]:
            continue
        ev_i = nearest_index(inputs.event_t_ns, slot_t)
        imu_lo, imu_hi = imu_sample_range(inputs.imu_t_ns, t0, t_last)
        lo = np.array([first, rgb_i[0], ev_i[0], imu_lo], np.int64)
        if split in rules.disjoint_splits and _shares_samples(lo, reach[split]):
            continue
        reason = None
        if min(pos) < 0:
            reason = "missing_scan"
        elif rgb_i[0] < 0 or np.max(np.abs(slot_t - scan_t)) > rules.max_pair_gap_ns:
            reason = "no_rgb_frame"
        elif ev_i[0] < 0 or np.max(np.abs(inputs.event_t_ns[ev_i] - slot_t)) > rules.event_max_gap_ns:
            reason = "no_event_frame"
        elif slot_t[0] < inputs.trajectory_span_ns[0] or slot_t[-1] > inputs.trajectory_span_ns[1]:
            reason = "outside_trajectory"
        elif not imu_covered(inputs.imu_t_ns, imu_lo, imu_hi, rules.imu_max_gap_ns):
            reason = "imu_gap"
        elif _split_of(t_last, inputs, rules) != split or any(
                _shares_samples(lo, reach[other]) for other in reach if other != split):
            reason = "split_boundary"
        if reason is None:
            speed = float(np.mean(speed_at(slot_t)))
            if speed < rules.min_speed_mps:
                reason = "standing_still"
        if reason is not None:
            counts[reason] += 1
            continue
        rows.append((inputs.scan_ids[pos], scan_t, inputs.rgb_frame[rgb_i], slot_t, ev_i,
                     np.int64(t0), np.str_(split), np.float64(speed)))
        next_allowed[split] = int(slot_t[0]) + rules.stride_ns[split] - rules.stride_tolerance_ns
        hi = np.array([inputs.scan_ids[pos[-1]], rgb_i[-1], ev_i[-1], imu_hi], np.int64)
        reach[split] = np.maximum(reach[split], hi)
    return _stack(rows, rules.frames), counts


def _stack(rows: list[tuple[Any, ...]], frames: int) -> WindowPlan:
    if not rows:
        empty = np.zeros((0, frames), np.int64)
        return WindowPlan(empty, empty, empty, empty, empty, np.zeros(0, np.int64), np.zeros(0, "<U5"),
                          np.zeros(0))
    cols = list(zip(*rows, strict=True))
    per_frame = [np.stack(c).astype(np.int64) for c in cols[:5]]
    return WindowPlan(per_frame[0], per_frame[1], per_frame[2], per_frame[3], per_frame[4],
                      np.asarray(cols[5], np.int64), np.asarray(cols[6], "<U5"), np.asarray(cols[7], np.float64))
