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
- Depth/flow truth (`depth_truth`, mini and full) is written at the LiDAR's sample times only, which keeps
  truth/ small (10 Hz; every frame's pose and time are in truth anyway): for each scan, the left RGB camera's
  frame whose mid-exposure is nearest the scan's last column (`stages.simulate.schedule.depth_truth_frames`),
  rendered for every RGB and event camera of the preset in its rectified camera
  (`pipeline.camera_geometry.rectified_cameras`, mode auto), all under that left frame's index.
- `camera_pixels=False` (`SimulateParams.camera_pixels`, `octo simulate --no-camera-pixels`) keeps the world and
  the LiDAR but renders no camera: the cameras publish what the `sync` preset publishes (FLIR `meta` with
  camera_time and line_status, event packets with every trigger and TIME_HIGH word but no CD event), there is no
  `image_raw/ffmpeg` topic, and truth holds no depth/flow or CD events. Decode and clock sync need nothing else,
  so a full-resolution LiDAR + IMU benchmark recording costs minutes instead of hours.
- The LiDAR's measurement noise is `LidarNoise` (`OS1_NOISE`, the same for every preset; its docstring gives the
  datasheet figures and what is assumed beyond them).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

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
class LidarNoise:
    """What makes a simulated Ouster return differ from the exact ray-cast range (seeded, deterministic).

    Source: the Ouster OS1 datasheet (OS1 "High Resolution Imaging LIDAR", gen-1 datasheet, section "Optical
    performance"): range 0.8-120 m on an 80 % reflective lambertian target (0.8-40 m at 10 %), range repeatability
    (1 sigma) +-1.5 cm at SNR > 250, +-3 cm at SNR 100, +-10 cm at SNR 12, zero range bias on lambertian targets.
    Later OS1 revisions state precision of the same order (about 1-3 cm 1 sigma by range band); we take:

    - range noise: zero-mean Gaussian with std `range_std_near_m` (1.5 cm, the datasheet's high-SNR figure) for a
      true range up to `near_range_m` (20 m), and `range_std_far_m` (3 cm, its SNR-100 figure) beyond. Assumed:
      SNR falls with range, so street surfaces within 20 m are in the SNR > 250 regime and farther ones near SNR
      100; reflectivity does not change the std (the datasheet gives it per SNR, not per reflectivity), and the
      SNR-12 figure (10 cm, dark targets near their range limit) is not modelled;
    - range limit: no return when the true or the noisy range is above `max_range_m` (120 m, the datasheet's 80 %
      target limit) or below `min_range_m` (0.5 m, the minimum range of the point cloud in firmware 2.x);
    - grazing incidence: no return when the angle between the beam and the surface normal exceeds
      `grazing_cutoff_deg` (87 deg). Assumed (the datasheet gives none): at 87 deg an 850 nm return of a road
      surface is under the detection threshold; from the 1.85 m roof mount that ends the road returns at about
      35 m, in line with the datasheet's 40 m for 10 % targets;
    - drop-out: each remaining return is lost independently with probability `dropout_rate` (1 %). Assumed (no
      datasheet figure): a stand-in for the returns a real OS1 loses on dark, wet or specular patches and edges.

    Truth keeps the exact range; `truth/lidar/scans` also holds the reported range and why a pixel has no return.
    """

    range_std_near_m: float = 0.015
    range_std_far_m: float = 0.03
    near_range_m: float = 20.0
    max_range_m: float = 120.0
    min_range_m: float = 0.5
    grazing_cutoff_deg: float = 87.0
    dropout_rate: float = 0.01

    def range_std_m(self, true_range_m: np.ndarray) -> np.ndarray:
        """(...) float64 std (m) of the range noise at each true range (m)."""
        r = np.asarray(true_range_m, dtype=np.float64)
        return np.where(r <= self.near_range_m, self.range_std_near_m, self.range_std_far_m)


OS1_NOISE = LidarNoise()
EXACT_LIDAR = LidarNoise(range_std_near_m=0.0, range_std_far_m=0.0, grazing_cutoff_deg=90.0, dropout_rate=0.0)


@dataclass(frozen=True)
class LidarSpec:
    """Ouster sensor mode: rows x columns at rate_hz, and its measurement noise."""

    rows: int
    cols: int
    rate_hz: int
    noise: LidarNoise = OS1_NOISE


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
    depth_truth: bool  # depth/flow truth at the LiDAR's sample frames (see the module doc)
    imu_rate_hz: float = 400.0
    gps_rate_hz: float = 5.0
    time_status_period_s: float = 0.02
    event_packet_period_us: int = 1000
    chunk_s: float = 1.0
    camera_pixels: bool = True

    @property
    def render_cameras(self) -> bool:
        """Whether camera pixels (video, CD events, depth/flow truth) are rendered."""
        return self.render and self.camera_pixels

    @property
    def writes_depth_truth(self) -> bool:
        """Whether this recording gets depth/flow truth (`depth_truth` and rendered camera pixels)."""
        return self.depth_truth and self.render_cameras

    @property
    def left_rgb_camera(self) -> CameraSpec:
        """The RGB camera with role `left` (the reference camera of the depth truth)."""
        left = [c for c in self.rgb_cameras if c.role == "left"]
        if len(left) != 1:
            raise ValueError(f"preset {self.name!r} has {len(left)} RGB cameras with role left; it needs one")
        return left[0]

    def with_duration(self, duration_s: float | None) -> Preset:
        """This preset with another duration (None keeps the preset's)."""
        if duration_s is None:
            return self
        if duration_s < MIN_DURATION_S:
            raise ValueError(f"--duration {duration_s}: the drive model needs at least {MIN_DURATION_S:.0f} s "
                             "(rest, accelerate, turn, stop)")
        return replace(self, duration_s=float(duration_s))

    def with_camera_pixels(self, camera_pixels: bool) -> Preset:
        """This preset with or without rendered camera pixels (see the module doc)."""
        return self if camera_pixels == self.camera_pixels else replace(self, camera_pixels=bool(camera_pixels))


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
        depth_truth=False,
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
        depth_truth=True,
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
        depth_truth=True,
    ),
}


def get_preset(name: str, duration_s: float | None = None) -> Preset:
    """The named preset, optionally with another duration."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name].with_duration(duration_s)
