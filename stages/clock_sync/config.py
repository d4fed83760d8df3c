"""Parameters of the clock_sync stage and the per-sensor Kalman noise they resolve to.

`ClockSyncParams` is the stage's params section (`params.yaml: clock_sync`, loaded strictly with
`pipeline.config.load_section`). Kalman noise per sensor comes from the rig bundle (`sync.clock_filter`, and
`host_clock_filter` for the host clock); a sensor without one gets the paper's table (`kalman.KF_DEFAULTS`,
appendix "Per-sensor Kalman filter noise parameters") for its sync kind.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from schemas.rig import ClockFilterParams as RigClockFilter
from schemas.rig import SensorSpec
from stages.clock_sync.kalman import KF_DEFAULTS, ClockFilterParams

NS_PER_S = 1_000_000_000

# sync.kind in rig.yaml -> the Kalman filter row of the paper's table
FILTER_KIND = {
    "event_trigger": "event",
    "flir_line_status": "flir",
    "vectornav_syncin": "imu",
    "ouster_sync_pulse_in": "lidar",
    "host": "system",
}


@dataclass(frozen=True)
class ClockSyncParams:
    """clock_sync parameters.

    max_extrapolation_s: samples up to this far (s, device clock) outside a sensor's pulse span are mapped
        with the end state and flagged `extrapolated`; farther ones are dropped and counted.
    gate_sigma, gate_after: Kalman innovation gate (reject |y| / sqrt(S) > gate_sigma from pulse gate_after on).
    min_pulses: a sensor with fewer assigned pulses is not synced (an error entry in report and manifest).
    event_strategy: "on_read" (CD events are mapped when read, `events_on_main`) or "rewrite" (the stage
        writes `<event cam>/cd` with `t_ns`); both give identical times.
    qa_figures: write the per-sensor QA PNG.
    """

    max_extrapolation_s: float = 10.0
    gate_sigma: float = 5.0
    gate_after: int = 30
    min_pulses: int = 10
    event_strategy: Literal["on_read", "rewrite"] = "on_read"
    qa_figures: bool = True

    @property
    def max_extrapolation_ns(self) -> int:
        """`max_extrapolation_s` as int64 ns."""
        return int(round(self.max_extrapolation_s * NS_PER_S))


def _from_rig(spec: RigClockFilter) -> ClockFilterParams:
    return ClockFilterParams(float(spec.r_std_s) ** 2, (float(spec.q_diag[0]), float(spec.q_diag[1])))


def sensor_filter(sensor: SensorSpec) -> ClockFilterParams:
    """R and Q of a sensor: its rig.yaml `sync.clock_filter`, else the paper's defaults for its sync kind."""
    if sensor.sync.clock_filter is not None:
        return _from_rig(sensor.sync.clock_filter)
    return KF_DEFAULTS[FILTER_KIND[sensor.sync.kind]]


def host_filter(spec: RigClockFilter | None) -> ClockFilterParams:
    """R and Q of the host (bag record) clock: rig.yaml `host_clock_filter`, else the paper's system row."""
    return _from_rig(spec) if spec is not None else KF_DEFAULTS["system"]
