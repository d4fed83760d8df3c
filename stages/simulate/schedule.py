"""When the sensors sample: the Ouster's scan schedule, the FLIR frames' exposure times and the depth-truth frames.

Each schedule is decided once per run for the whole recording (`SimContext` caches them), so the publishers,
which work in time chunks, and the truth writers read the same times and cannot disagree:

- `LidarSchedule`: scans start every 1/rate_hz of main time from a random phase in the first period; a scan's
  columns fire evenly over its period (column j at start + j * period // columns), so the scan's last column
  (its end, the time a sample is labelled with) is start + (columns - 1) * period // columns;
- `FrameSchedule`: one FLIR camera's frames: exposure starts at each rising RGB_L edge, lasts the slow
  auto-exposure curve's 2-6 ms, and the image is rendered at mid-exposure `t_mid_ns`;
- `depth_truth_frames`: for each scan end the left RGB camera's frame whose `t_mid_ns` is nearest (the earlier
  one on a tie), none when no frame lies within `DEPTH_TRUTH_MAX_GAP_NS`; duplicates collapsed. Depth/flow truth
  is written at exactly these frames (`stages.simulate.depth_truth`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from schemas.units import NS_PER_MS, NS_PER_S

DEPTH_TRUTH_MAX_GAP_NS = 50 * NS_PER_MS


def scan_column_times_ns(start_ns: int, columns: int, rate_hz: int) -> np.ndarray:
    """(columns,) int64 main firing time of each column of a scan that starts at `start_ns` (evenly spaced)."""
    period_ns = NS_PER_S // rate_hz
    return np.int64(start_ns) + (np.arange(columns, dtype=np.int64) * period_ns) // columns


@dataclass(frozen=True)
class LidarSchedule:
    """The Ouster's scans: start_ns (S,) int64 main time of each scan's first column, increasing, every
    `period_ns`; every scan that starts inside the recording is in it (the last one may end after it)."""

    start_ns: np.ndarray
    columns: int
    rate_hz: int

    @classmethod
    def draw(cls, t_start_ns: int, t_end_ns: int, columns: int, rate_hz: int,
             rng: np.random.Generator) -> LidarSchedule:
        """Scans from a phase drawn uniformly in [0, period) after `t_start_ns`, up to `t_end_ns` (exclusive)."""
        period_ns = NS_PER_S // rate_hz
        first = int(t_start_ns) + int(rng.integers(0, period_ns))
        return cls(np.arange(first, int(t_end_ns), period_ns, dtype=np.int64), int(columns), int(rate_hz))

    @property
    def period_ns(self) -> int:
        """Main ns between scan starts."""
        return NS_PER_S // self.rate_hz

    def column_times_ns(self, scan: int) -> np.ndarray:
        """(columns,) int64 main firing time of each column of scan number `scan` (0-based)."""
        return scan_column_times_ns(int(self.start_ns[scan]), self.columns, self.rate_hz)

    @property
    def end_ns(self) -> np.ndarray:
        """(S,) int64 main time of each scan's last column."""
        return self.start_ns + ((self.columns - 1) * self.period_ns) // self.columns


@dataclass(frozen=True)
class FrameSchedule:
    """Every frame of one FLIR camera: frame f is exposed from trigger_ns[f] (an RGB_L rise) for exposure_us[f].

    trigger_ns, exposure_us, t_mid_ns: (F,) int64; the frame index is the position (= video pts). The exposure
    follows `exposure_us_at`, 4 ms +- 2 ms over a 9 s period with a per-camera phase.
    """

    trigger_ns: np.ndarray
    t_start_ns: int
    phase_rad: float
    trigger_period_ns: int

    def exposure_us_at(self, t_ns: np.ndarray) -> np.ndarray:
        """Auto-exposure curve: (N,) int64 µs within 2000..6000 of exposures starting at main `t_ns`."""
        t_s = (np.asarray(t_ns, dtype=np.int64) - self.t_start_ns) * 1e-9
        return np.rint(4000 + 2000 * np.sin(2 * np.pi * t_s / 9.0 + self.phase_rad)).astype(np.int64)

    @cached_property
    def exposure_us(self) -> np.ndarray:
        """(F,) int64 exposure time of each frame (µs)."""
        return self.exposure_us_at(self.trigger_ns)

    @cached_property
    def t_mid_ns(self) -> np.ndarray:
        """(F,) int64 main mid-exposure time of each frame (the render time)."""
        return self.trigger_ns + self.exposure_us * 500

    def next_t_mid_ns(self, frame: int) -> int:
        """Mid-exposure time of frame `frame + 1` (after the last frame: the next trigger the line would give)."""
        if frame + 1 < self.trigger_ns.size:
            return int(self.t_mid_ns[frame + 1])
        t = np.array([int(self.trigger_ns[frame]) + self.trigger_period_ns], dtype=np.int64)
        return int(t[0] + self.exposure_us_at(t)[0] * 500)


def nearest_frames(scan_end_ns: np.ndarray, t_mid_ns: np.ndarray,
                   max_gap_ns: int = DEPTH_TRUTH_MAX_GAP_NS) -> np.ndarray:
    """(S,) int64 index of the frame whose `t_mid_ns` (increasing) is nearest each scan end, -1 when none is
    within `max_gap_ns`; on a tie the earlier frame."""
    ends = np.asarray(scan_end_ns, dtype=np.int64)
    t_mid = np.asarray(t_mid_ns, dtype=np.int64)
    if t_mid.size == 0:
        return np.full(ends.size, -1, dtype=np.int64)
    j = np.clip(np.searchsorted(t_mid, ends, side="left"), 1, max(t_mid.size - 1, 1))
    before = np.clip(j - 1, 0, t_mid.size - 1)
    after = np.clip(j, 0, t_mid.size - 1)
    gap_before, gap_after = np.abs(ends - t_mid[before]), np.abs(t_mid[after] - ends)
    best = np.where(gap_after < gap_before, after, before)
    return np.where(np.abs(t_mid[best] - ends) <= max_gap_ns, best, -1).astype(np.int64)


def depth_truth_frames(lidar: LidarSchedule, left: FrameSchedule,
                       max_gap_ns: int = DEPTH_TRUTH_MAX_GAP_NS) -> np.ndarray:
    """Sorted unique int64 frame indices of the left RGB camera nearest a scan end (see the module doc)."""
    best = nearest_frames(lidar.end_ns, left.t_mid_ns, max_gap_ns)
    return np.unique(best[best >= 0]).astype(np.int64)
