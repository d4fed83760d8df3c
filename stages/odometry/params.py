"""Parameters of the odometry stage (`params.yaml: odometry`), loaded strictly into a frozen dataclass.

Light on purpose: the stage declaration (`stages.odometry`) imports this module for the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pipeline.errors import ConfigError

BackendName = Literal["kiss_icp", "rko_lio"]
ReturnName = Literal["first", "second"]
SeedName = Literal["imu", "zero"]


@dataclass(frozen=True)
class OdometryParams:
    """Every tunable of the odometry stage.

    Sensors: lidar / imu: rig sensor names ("" = the rig's only `ouster_lidar` / `vectornav_imu`).
    Points (`points`): min_range_m, max_range_m crop the ranges (zero returns are always dropped first);
        return_index: which return of a dual-return profile ("first" by default).
    Backend (`backends`): backend "kiss_icp" (default) or "rko_lio"; voxel_size_m (map voxel, both);
        max_points_per_voxel, initial_threshold_m, min_motion_m, max_iterations (kiss-icp);
        max_correspondence_m, initialization_phase, max_expected_jerk, min_beta, double_downsample (rko-lio);
        threads: registration threads per process (kiss-icp fixes it for the process on first use).
    seed_velocity: how the first scan's motion is primed: "imu" integrates the VectorNav from a standstill
        before the first scan (falls back to zero with a warning), "zero" assumes the car is at rest.
    Refinement (`refine`): refine_passes (0 = first pass only); refine_window (scans each side in the local
        map); refine_voxel_m (map and scan downsampling); refine_max_corr_m (ICP gate); refine_iterations.
    Whole-trajectory smoothing, after the first pass and after every refinement pass (`fusion`, `smooth`):
        imu_fusion: the LiDAR poses fused with the IMU (gyro and accelerometer between scans, biases and gravity
        estimated); fusion_pair_scans (LiDAR relative poses over 1..this many scans), fusion_lidar_sigma_m /
        fusion_lidar_sigma_rad (their noise, body frame, m and rad); imu_gyro_noise_radps_sqrt_hz (rad/s/sqrt(Hz))
        and imu_accel_noise_mps2_sqrt_hz (m/s^2/sqrt(Hz)): white-noise densities (twice the VN-100 datasheet's
        0.0035 deg/s/sqrt(Hz) and 0.14 mg/sqrt(Hz), for what the model leaves out: bias drift, interpolation);
        imu_gyro_bias_radps / imu_accel_bias_mps2: prior sigmas of the constant biases.
        Without an IMU (or imu_fusion False): smooth (positions under a white-jerk prior), smooth_lidar_sigma_m
        (per-scan position noise, m), smooth_jerk_sigma_mps3 (white-jerk prior, m/s^3).
    Outputs: scans_per_chunk (deskewed scans per NPZ file); write_scans (False: poses only); figure;
        keep_steps (also write the poses after every step, `steps/<step>/`).
    min_scans: fewer scans with times than this is an error.
    """

    lidar: str = ""
    imu: str = ""
    backend: BackendName = "kiss_icp"
    min_range_m: float = 1.0
    max_range_m: float = 100.0
    return_index: ReturnName = "first"
    voxel_size_m: float = 1.0
    max_points_per_voxel: int = 20
    initial_threshold_m: float = 2.0
    min_motion_m: float = 0.1
    max_iterations: int = 500
    max_correspondence_m: float = 0.5
    initialization_phase: bool = False
    max_expected_jerk: float = 3.0
    min_beta: float = 200.0
    double_downsample: bool = True
    threads: int = 1
    seed_velocity: SeedName = "imu"
    refine_passes: int = 2
    refine_window: int = 5
    refine_voxel_m: float = 0.25
    refine_max_corr_m: float = 0.5
    refine_iterations: int = 15
    imu_fusion: bool = True
    fusion_pair_scans: int = 1
    fusion_lidar_sigma_m: float = 0.01
    fusion_lidar_sigma_rad: float = 1e-3
    imu_gyro_noise_radps_sqrt_hz: float = 1.2e-4
    imu_accel_noise_mps2_sqrt_hz: float = 2.8e-3
    imu_gyro_bias_radps: float = 0.01
    imu_accel_bias_mps2: float = 0.1
    smooth: bool = True
    smooth_lidar_sigma_m: float = 0.005
    smooth_jerk_sigma_mps3: float = 3.0
    scans_per_chunk: int = 50
    write_scans: bool = True
    figure: bool = True
    keep_steps: bool = False
    min_scans: int = 5


def check_params(p: OdometryParams) -> None:
    """Refuse values that cannot work (ConfigError naming the key and the fix)."""
    where = "params.yaml: odometry"
    if not 0.0 <= p.min_range_m < p.max_range_m:
        raise ConfigError(f"{where}: min_range_m={p.min_range_m} / max_range_m={p.max_range_m}; need "
                          "0 <= min_range_m < max_range_m")
    for name in ("voxel_size_m", "refine_voxel_m", "refine_max_corr_m", "max_correspondence_m", "fusion_lidar_sigma_m",
                 "fusion_lidar_sigma_rad", "imu_gyro_noise_radps_sqrt_hz", "imu_accel_noise_mps2_sqrt_hz",
                 "imu_gyro_bias_radps", "imu_accel_bias_mps2", "smooth_lidar_sigma_m", "smooth_jerk_sigma_mps3"):
        if getattr(p, name) <= 0:
            raise ConfigError(f"{where}: {name}={getattr(p, name)} must be > 0")
    for name in ("threads", "refine_passes", "refine_window", "scans_per_chunk", "min_scans", "refine_iterations",
                 "fusion_pair_scans"):
        if getattr(p, name) < (1 if name in ("scans_per_chunk", "min_scans", "refine_iterations", "refine_window",
                                             "fusion_pair_scans") else 0):
            raise ConfigError(f"{where}: {name}={getattr(p, name)} is out of range")
    if p.min_scans < 3:
        raise ConfigError(f"{where}: min_scans={p.min_scans}; odometry needs at least 3 scans")
