"""Parameters of the windows stage (`params.yaml: windows`), loaded strictly into a frozen dataclass.

Light on purpose: the stage declaration (`stages.windows`) imports this module for the CLI. Defaults are the
paper's (sections 3 and 5, the late-fusion hyper-parameter table): 8 frames 0.2 s apart (a 1.4 s window), the
IMU over 1.6 s at 400 Hz (640 samples), training windows every 0.4 s (1 s overlap), held-out windows without
overlap, RGB and events 192 x 192, LiDAR cropped to the forward 90 degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.errors import ConfigError

SPLITS = ("train", "val", "test")
_NO_CLI = {"cli": False}


@dataclass(frozen=True)
class WindowsParams:
    """Every tunable of the windows stage.

    Sensors ("" = the rig's own choice): lidar (the only `ouster_lidar`), rgb_camera (the `flir_camera` with role
        left), event_camera (the `event_camera` with role left, else the only one), imu (the only `vectornav_imu`),
        can (the `can` sensor; no CAN = steering targets NaN, with a warning); steering_signal: the decoded CAN
        signal (`<message>.<signal>` of the DBC, degrees) the steering targets are read from.
    Window: frames per window, frame_spacing_s between their LiDAR scans (rounded to whole scans), imu_window_s
        (centred on the window) resampled at imu_rate_hz; a window is dropped when the IMU has a gap longer than
        imu_max_gap_ms inside it, or a frame has no left RGB frame within max_pair_gap_ms of its scan, or no event
        readout within event_max_gap_ms of that RGB frame.
    Sampling: train_stride_s between training windows, eval_stride_s at least between val/test windows, which
        moreover share no raw sample (scan, RGB frame, event readout, IMU sample the interpolation reads) with each
        other: with the 1.6 s IMU span they start at least 1.6 s apart; min_speed_mps: a window whose mean body
        speed is lower is "standing still" and dropped.
    Splits: the recording is cut into blocks of split_block_s from the first time all its windowed sensors have
        data; block k belongs to split
        split_cycle[k % len(split_cycle)]; a window whose IMU span reaches into a block of another split, or that
        reads a raw sample a window of another split reads, is dropped (`stages.windows.plan`: no raw sample feeds
        two splits).
    Images: image_px (side of the square RGB and event images: the centred square of the rectified image,
        area-averaged), lidar_fov_deg (the forward field of view kept of the range image).
    Storage: windows_per_shard (windows per shard directory of .npy arrays); qa_figures: a figure of the first
        window (its frames of every sensor) for the report.
    """

    lidar: str = ""
    rgb_camera: str = ""
    event_camera: str = ""
    imu: str = ""
    can: str = ""
    steering_signal: str = "STEER.STEER_ANGLE"
    frames: int = 8
    frame_spacing_s: float = 0.2
    imu_window_s: float = 1.6
    imu_rate_hz: float = 400.0
    imu_max_gap_ms: float = 10.0
    max_pair_gap_ms: float = 50.0
    event_max_gap_ms: float = 5.0
    train_stride_s: float = 0.4
    eval_stride_s: float = 1.4
    min_speed_mps: float = 1.0
    split_block_s: float = 3.0
    split_cycle: tuple[str, ...] = field(default=("train", "train", "val", "test"), metadata=_NO_CLI)
    image_px: int = 192
    lidar_fov_deg: float = 90.0
    windows_per_shard: int = 16
    qa_figures: bool = True


def check_params(p: WindowsParams) -> None:
    """A ConfigError naming the key for values the stage cannot use."""
    where = "params.yaml: windows"
    positive = {"frames": p.frames, "frame_spacing_s": p.frame_spacing_s, "imu_window_s": p.imu_window_s,
                "imu_rate_hz": p.imu_rate_hz, "train_stride_s": p.train_stride_s, "eval_stride_s": p.eval_stride_s,
                "split_block_s": p.split_block_s, "image_px": p.image_px, "lidar_fov_deg": p.lidar_fov_deg,
                "windows_per_shard": p.windows_per_shard}
    for key, value in positive.items():
        if not value > 0:
            raise ConfigError(f"{where}.{key} must be > 0, got {value}")
    if p.lidar_fov_deg > 360:
        raise ConfigError(f"{where}.lidar_fov_deg must be at most 360, got {p.lidar_fov_deg}")
    bad = sorted(set(p.split_cycle) - set(SPLITS))
    if not p.split_cycle or bad:
        raise ConfigError(f"{where}.split_cycle must be a non-empty list of {list(SPLITS)}, got "
                          f"{list(p.split_cycle)}")
    span_s = (p.frames - 1) * p.frame_spacing_s
    if p.imu_window_s < span_s:
        raise ConfigError(f"{where}.imu_window_s ({p.imu_window_s}) must cover the window's frames ({span_s} s)")
    if p.split_block_s < p.imu_window_s:
        raise ConfigError(f"{where}.split_block_s ({p.split_block_s}) must be at least imu_window_s "
                          f"({p.imu_window_s}): no window would fit in a block")
