"""Simulator presets: what a simulated recording contains and at which resolutions and rates.

`sync`: only the sync-bearing topics (event trigger packets, FLIR meta, VectorNav TimeGroup and IMU, Ouster time
status, GPS and CAN); nothing is rendered, so long recordings for clock tests are cheap.
`mini`: about 15 s, reduced resolutions, one camera of each kind, all topics, the coded PPS phase inside.
`full`: the real rig's resolutions and rates (two event cameras 640x480, two FLIR 1920x1456, Ouster 64x2048).

Assumptions (documented here because the real rig does not fix them):
- The recording starts `start_main_s` before main second 0 (the first coded PPS), as when the recorder is started
  before the Teensy's START; so the first block's coded seconds 0..5 are inside the recording.
- Presets with one camera of a kind use `cam0` / `event_camera_0` and give it the role `left` (the ground-truth
  reference camera); `full` follows the real rig: index 1 is left, index 0 right.
- Truth depth/flow is written every `truth_every_n_frames` RGB frames (10 Hz for mini) to keep truth/ small;
  every frame's pose and time are in truth anyway.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

MIN_DURATION_S = 8.0  # the shortest drive `Trajectory` plans (rest, accelerate, turn, stop)


@dataclass(frozen=True)
class CameraSpec:
    """One camera: ROS name, role, resolution (px) and horizontal field of view (deg)."""

    name: str
    role: str
    width: int
    height: int
    hfov_deg: float


@dataclass(frozen=True)
class LidarSpec:
    """Ouster sensor mode: rows x columns at rate_hz."""

    rows: int
    cols: int
    rate_hz: int


@dataclass(frozen=True)
class Preset:
    """Everything that decides what a simulated recording holds (durations in s, rates in Hz)."""

    name: str
    duration_s: float
    start_main_s: float
    render: bool
    lidar: LidarSpec
    rgb_cameras: tuple[CameraSpec, ...]
    event_cameras: tuple[CameraSpec, ...]
    event_render_hz: float
    truth_every_n_frames: int
    imu_rate_hz: float = 400.0
    gps_rate_hz: float = 5.0
    time_status_period_s: float = 0.02
    event_packet_period_us: int = 1000
    chunk_s: float = 1.0

    def with_duration(self, duration_s: float | None) -> Preset:
        """This preset with another duration (None keeps the preset's)."""
        if duration_s is None:
            return self
        if duration_s < MIN_DURATION_S:
            raise ValueError(f"--duration {duration_s}: the drive model needs at least {MIN_DURATION_S:.0f} s "
                             "(rest, accelerate, turn, stop)")
        return replace(self, duration_s=float(duration_s))


# The real rig's cameras (REFERENCE_PIPELINE 0.3): index 1 is left, index 0 right.
RIG_RGB_CAMERAS = (CameraSpec("cam1", "left", 1920, 1456, 70.0), CameraSpec("cam0", "right", 1920, 1456, 70.0))
RIG_EVENT_CAMERAS = (
    CameraSpec("event_camera_1", "left", 640, 480, 70.0),
    CameraSpec("event_camera_0", "right", 640, 480, 70.0),
)

PRESETS: dict[str, Preset] = {
    "sync": Preset(
        name="sync",
        duration_s=60.0,
        start_main_s=-3.0,
        render=False,
        lidar=LidarSpec(64, 1024, 10),
        rgb_cameras=RIG_RGB_CAMERAS,
        event_cameras=RIG_EVENT_CAMERAS,
        event_render_hz=0.0,
        truth_every_n_frames=0,
        event_packet_period_us=50_000,  # trigger-only streams: fewer, larger packets keep long recordings cheap
    ),
    "mini": Preset(
        name="mini",
        duration_s=15.0,
        start_main_s=-3.0,
        render=True,
        lidar=LidarSpec(64, 1024, 10),
        rgb_cameras=(CameraSpec("cam0", "left", 480, 360, 70.0),),
        event_cameras=(CameraSpec("event_camera_0", "left", 320, 240, 70.0),),
        event_render_hz=250.0,
        truth_every_n_frames=10,
    ),
    "full": Preset(
        name="full",
        duration_s=60.0,
        start_main_s=-3.0,
        render=True,
        lidar=LidarSpec(64, 2048, 10),
        rgb_cameras=RIG_RGB_CAMERAS,
        event_cameras=RIG_EVENT_CAMERAS,
        event_render_hz=500.0,
        truth_every_n_frames=10,
    ),
}


def get_preset(name: str, duration_s: float | None = None) -> Preset:
    """The named preset, optionally with another duration."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name].with_duration(duration_s)
