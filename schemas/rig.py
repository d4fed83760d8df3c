"""The rig bundle schema: `rig.yaml` -> frozen dataclasses (strict: unknown or mistyped keys are errors).

A rig bundle is a directory with `rig.yaml` plus the files it names (Ouster metadata JSON, CAN DBC, camera
calibrations). Each sensor names its topic(s), message type, role, geometry (`body_T_sensor`, row-major 4x4,
float64; body frame x forward, y left, z up), optional camera model, and how its clock is synchronised.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pipeline.config import from_mapping, read_yaml
from pipeline.errors import ConfigError

SensorKind = Literal["event_camera", "flir_camera", "ouster_lidar", "vectornav_imu", "gnss", "can"]
SyncKind = Literal["event_trigger", "flir_line_status", "vectornav_syncin", "ouster_sync_pulse_in", "host"]


@dataclass(frozen=True)
class ClockFilterParams:
    """Kalman clock-fit noise: measurement std (s) and per-second random-walk variances [offset s^2/s, skew 1/s]."""

    r_std_s: float
    q_diag: tuple[float, float]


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
    """The Teensy coded-PPS protocol (REFERENCE_PIPELINE 3.2), in ms and s."""

    block_s: int = 256
    max_code: int = 6
    base_pulse_ms: int = 10
    wide_base_ms: int = 20
    wide_step_ms: int = 10
    split_rise_base_ms: int = 30
    split_rise_step_ms: int = 10
    trigger_hz: int = 100


@dataclass(frozen=True)
class Rig:
    """A whole rig bundle."""

    name: str
    sensors: dict[str, SensorSpec]
    pps: PpsProtocol
    host_clock_filter: ClockFilterParams


@dataclass(frozen=True)
class RigBundle:
    """A parsed rig bundle and the directory its relative file names resolve against."""

    directory: Path
    rig: Rig

    def file(self, relname: str) -> Path:
        """Absolute path of a file named in rig.yaml; a clear error when it is missing."""
        path = self.directory / relname
        if not path.is_file():
            raise ConfigError(f"{self.directory / 'rig.yaml'} names {relname!r}, which is not in the bundle")
        return path


def load_rig(directory: str | Path) -> RigBundle:
    """Parse `<directory>/rig.yaml` strictly (errors name the key and the file)."""
    directory = Path(directory)
    path = directory / "rig.yaml"
    rig = from_mapping(Rig, read_yaml(path), str(path))
    for name, sensor in rig.sensors.items():
        if len(sensor.body_T_sensor) != 16:
            raise ConfigError(f"{path}: sensors.{name}.body_T_sensor must have 16 numbers (row-major 4x4)")
    return RigBundle(directory, rig)
