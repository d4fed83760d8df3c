"""A sequence as a stream of 0.2 s steps (what streaming inference reads, `stages.embed`): the windows stage's
per-frame model inputs one step at a time, and the IMU of the window that ends at each step.

Steps are the scans `step_scans` apart from the sequence's first deskewed scan (scan numbers s0, s0 + step, ...: one
phase of the scan lattice, what a robot running every 0.2 s sees), each paired as a window's slot is (`plan`): the
left RGB frame nearest the scan's reference time (its mid-exposure time is the step time) within max_pair_gap, the
event readout nearest that time within event_max_gap. A lattice scan that is missing or cannot be paired is a broken
step (its reason is one of `BREAKS`, named as in `plan.REJECT_REASONS`); a stream restarts after it. The window
ending at step j is steps j - T + 1 .. j when none of them is broken; its IMU is made exactly as the windows stage
makes a window's (1.6 s centred on the middle of its first and last step times, interpolated onto the 400 Hz grid,
rotated into the body frame) and must pass the same gap rule. Frames come from the windows stage's own functions
(`WindowSources`), so a step window that coincides with a stored window has that window's arrays, bit for bit.

What the windows stage needs and this does not: the trajectory span and the speed filter (a robot embeds standing
still too), the split blocks and strides (every step is read), the ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.stage_contract import StageInputs
from stages.windows.params import WindowsParams
from stages.windows.plan import imu_covered, imu_sample_range, imu_span, nearest_index
from stages.windows.stage import WindowSources

BREAKS = ("missing_scan", "no_rgb_frame", "no_event_frame")  # why a step is broken (as `plan.REJECT_REASONS`)


@dataclass(frozen=True)
class StepPlan:
    """K lattice steps, all (K,) int64 except `broken`: scan numbers, their reference times (-1 when missing), the
    paired RGB frame (-1 when broken) and its time (the step time; the scan's time when unpaired, -1 when the scan
    is missing), the event readout row (-1 when broken); broken (K,) str: "" or the first reason the step cannot
    be used."""

    scan: np.ndarray
    scan_t_ns: np.ndarray
    rgb_frame: np.ndarray
    t_ns: np.ndarray
    event_index: np.ndarray
    broken: np.ndarray

    def __len__(self) -> int:
        return int(self.scan.shape[0])


def plan_steps(scan_ids: np.ndarray, scan_t_ns: np.ndarray, rgb_frame: np.ndarray, rgb_t_ns: np.ndarray,
               event_t_ns: np.ndarray, step_scans: int, max_pair_gap_ns: int, event_max_gap_ns: int) -> StepPlan:
    """The step lattice of a sequence (module docstring); inputs as `plan.PlanInputs` (sorted int64 ns)."""
    scan = np.arange(int(scan_ids[0]), int(scan_ids[-1]) + 1, step_scans, dtype=np.int64)
    pos = np.searchsorted(scan_ids, scan)
    found = (pos < scan_ids.size) & (scan_ids[np.minimum(pos, scan_ids.size - 1)] == scan)
    t_scan = np.where(found, scan_t_ns[np.minimum(pos, scan_ids.size - 1)], -1)
    rgb_i = nearest_index(rgb_t_ns, t_scan)
    paired = found & (rgb_i >= 0) & (np.abs(rgb_t_ns[np.maximum(rgb_i, 0)] - t_scan) <= max_pair_gap_ns)
    t_ns = np.where(paired, rgb_t_ns[np.maximum(rgb_i, 0)], t_scan)
    ev_i = nearest_index(event_t_ns, t_ns)
    broken = np.full(scan.shape, "", dtype=object)
    broken[(ev_i < 0) | (np.abs(event_t_ns[np.maximum(ev_i, 0)] - t_ns) > event_max_gap_ns)] = "no_event_frame"
    broken[~paired] = "no_rgb_frame"
    broken[~found] = "missing_scan"
    ok = broken == ""
    return StepPlan(scan, t_scan, np.where(ok, rgb_frame[np.maximum(rgb_i, 0)], -1), t_ns,
                    np.where(ok, ev_i, -1), broken.astype(str))


class StepReader:
    """The steps of one sequence's stage outputs (`WindowSources` inputs; ground_truth not needed) under the
    windows params `p` (those the sequence's windows were made with)."""

    def __init__(self, p: WindowsParams, inputs: StageInputs) -> None:
        self.src = WindowSources(p, inputs)
        self.rules = self.src.plan_rules()
        s = self.src
        self.plan = plan_steps(s.scan_ids, s.scan_t_ns, s.rgb_frame, s.rgb_t_ns, s.bank.t_ns, self.rules.step_scans,
                               self.rules.max_pair_gap_ns, self.rules.event_max_gap_ns)

    def frames(self, k: int) -> dict[str, np.ndarray]:
        """Step k's frames (not broken): rgb (3, S, S) uint8, events (C, S, S) float16, lidar_range_m (H, Wc)
        float32, as the windows stage stores one slot."""
        p = self.plan
        return {"rgb": self.src.caches.get("rgb", int(p.rgb_frame[k])),
                "events": self.src.caches.get("events", int(p.event_index[k])),
                "lidar_range_m": self.src.caches.get("lidar", int(p.scan[k]))}

    def window_imu(self, k: int, frames: int) -> tuple[int, np.ndarray | None]:
        """(first IMU grid time ns, (T, 6) float32 body-frame IMU) of the window of `frames` steps ending at step k
        (the windows stage's rule); the array is None when the raw IMU does not cover it within the gap rule."""
        r = self.rules
        t0, t_last = imu_span(int(self.plan.t_ns[k - frames + 1]), int(self.plan.t_ns[k]), r)
        lo, hi = imu_sample_range(self.src.imu_t_ns, t0, t_last)
        if not imu_covered(self.src.imu_t_ns, lo, hi, r.imu_max_gap_ns):
            return t0, None
        return t0, self.src.imu_window(t0, r.imu_samples, r.imu_window_ns)

    def close(self) -> None:
        """Close the video."""
        self.src.close()
