"""The backend interface: scans in, one body pose per scan out (at the scan's deskew reference time).

Frames: `body_T_lidar` (the rig's LiDAR extrinsic) maps sensor-frame points to the body frame (x forward, y left,
z up). The world frame of a run is the backend's odometry frame; evaluation aligns it to truth with SE(3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pyarrow as pa

from pipeline.errors import ConfigError
from stages.odometry.params import OdometryParams
from stages.odometry.points import ScanPoints


@dataclass(frozen=True)
class BackendContext:
    """What a backend may need besides the scans.

    body_T_lidar (4,4), body_T_imu (4,4) or None; imu: the synced VectorNav table (`t_ns`, `accel_*_mps2`,
    `gyro_*_radps`, IMU frame) or None; seed_twist (6,) body-frame [v m/s, w rad/s] at the first scan;
    scan_period_s: nominal time between scans."""

    body_T_lidar: np.ndarray
    body_T_imu: np.ndarray | None
    imu: pa.Table | None
    seed_twist: np.ndarray
    scan_period_s: float


class Backend(Protocol):
    """One odometry run: `register` each scan in time order."""

    name: str

    def register(self, points: ScanPoints) -> np.ndarray:
        """world_T_body (4,4) float64 at `points.t_ref_ns` after registering the scan."""
        ...


def make_backend(params: OdometryParams, context: BackendContext) -> Backend:
    """The backend `params.backend` names (ConfigError with the fix when it cannot run)."""
    if params.backend == "kiss_icp":
        from stages.odometry.backends.kiss import KissBackend

        return KissBackend(params, context)
    if params.backend == "rko_lio":
        if context.imu is None or context.body_T_imu is None:
            raise ConfigError("odometry backend 'rko_lio' needs the VectorNav IMU on the main clock, but the synced "
                              "output has no IMU table (or the rig no vectornav_imu); rerun clock_sync with the "
                              "IMU, or set odometry.backend: kiss_icp (LiDAR only)")
        from stages.odometry.backends.rko import RkoBackend

        return RkoBackend(params, context)
    raise ConfigError(f"params.yaml: odometry.backend={params.backend!r}; use 'kiss_icp' or 'rko_lio'")
