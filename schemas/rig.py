"""The rig bundle schema: the frozen dataclasses `rig.yaml` is loaded into (by `pipeline.rig_bundle.load_rig`,
strictly: unknown or mistyped keys are errors). This module is the ground floor and imports nothing of ours.

A rig bundle is a directory with `rig.yaml` plus the files it names (Ouster metadata JSON, CAN DBC, camera
calibrations). Each sensor names its topic(s), message type, role, geometry (`body_T_sensor`, row-major 4x4,
float64; body frame x forward, y left, z up), optional camera model, and how its clock is synchronised.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

SensorKind = Literal["event_camera", "flir_camera", "ouster_lidar", "vectornav_imu", "gnss", "can"]
SyncKind = Literal["event_trigger", "flir_line_status", "vectornav_syncin", "ouster_sync_pulse_in", "host"]


@dataclass(frozen=True)
class ClockFilterParams:
    """Kalman clock-fit noise: measurement std (s) and per-second random-walk variances [offset s^2/s, skew 1/s].

    The one clock-filter parameter type of the project (rig.yaml `sync.clock_filter`, the paper's defaults).
    """

    r_std_s: float
    q_diag: tuple[float, float]

    @property
    def r_var_s2(self) -> float:
        """Measurement variance R (s^2)."""
        return self.r_std_s**2


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics (px) and plumb_bob distortion [k1, k2, p1, p2, k3]."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, float, float, float, float]


@dataclass(frozen=True)
class SyncSpec:
    """How a sensor's clock is tied to the main clock: the Teensy line it sees and the extraction method."""

    kind: SyncKind
    line: str | None = None
    clock_filter: ClockFilterParams | None = None


@dataclass(frozen=True)
class SensorSpec:
    """One sensor of the rig."""

    kind: SensorKind
    topic: str
    msgtype: str
    role: str
    body_T_sensor: tuple[float, ...]
    sync: SyncSpec
    extra_topics: dict[str, str] = field(default_factory=dict)
    camera: CameraModel | None = None
    metadata: str | None = None
    dbc: str | None = None


@dataclass(frozen=True)
class PpsProtocol:
    """The Teensy coded-PPS protocol (REFERENCE_PIPELINE 3.2), in ms and s; the defaults are the firmware's.

    The one source of these constants: the simulator's firmware model (`stages.simulate.teensy`) and the
    coded-PPS decoder (`stages.clock_sync.coded_pps`) both read them from the rig, and the simulator writes the
    values it used into its `rig.yaml`.

    block_s: seconds per coded block (ppsIndex counts mod block_s); max_code: codes k = 0..max_code.
    tick_ms: the firmware's timer tick; every edge lies on it.
    base_pulse_ms: width of a plain (uncoded) pulse and of each pulse of a split pair.
    wide_base_ms, wide_step_ms: a wide-coded pulse (EVENT, LIDAR lines) is wide_base + k * wide_step ms.
    split_rise_base_ms, split_rise_step_ms: the second pulse of a split-coded pair (IMU, RGB_1HZ lines) rises
        split_rise_base + k * split_rise_step ms after the PPS.
    trigger_hz, trigger_high_ms: the camera trigger line (RGB_L): rate and high time, phase-locked to the PPS.
    """

    block_s: int = 256
    max_code: int = 6
    tick_ms: int = 5
    base_pulse_ms: int = 10
    wide_base_ms: int = 20
    wide_step_ms: int = 10
    split_rise_base_ms: int = 30
    split_rise_step_ms: int = 10
    trigger_hz: int = 100
    trigger_high_ms: int = 5


@dataclass(frozen=True)
class Rig:
    """A whole rig bundle."""

    name: str
    sensors: dict[str, SensorSpec]
    pps: PpsProtocol
    host_clock_filter: ClockFilterParams
