"""kiss-icp backend (`kiss_icp.kiss_icp.KissICP(load_config(None))`), driven scan by scan.

The stage deskews each scan itself (per-point main times, constant twist of the previous scan pair, reference =
the scan's latest point time) and hands kiss-icp the deskewed sensor-frame cloud with empty timestamps (its own
deskew normalises times per scan, which over-deskews partial scans, kiss-icp#209, and aborts on constant times).
The motion prior `last_delta` is seeded at the first scan and rescaled to each scan's actual time step, so
dropped scans do not break the constant-velocity prediction. kiss-icp poses are `lidar0_T_lidar` (the first
scan's sensor frame is its world); they are returned as `world_T_body` with world = body at the first scan.
"""

from __future__ import annotations

import numpy as np

from schemas.units import NS_PER_S
from stages.odometry.backends.base import BackendContext
from stages.odometry.deskew import constant_twist, deskew_by_time
from stages.odometry.params import OdometryParams
from stages.odometry.points import ScanPoints
from stages.odometry.se3 import inv, se3_exp, se3_log

_THREADS_FIXED: list[int] = []  # kiss-icp's thread count is a process-wide tbb::global_control


class KissBackend:
    """kiss-icp with stage-side deskew (see the module docstring)."""

    name = "kiss_icp"

    def __init__(self, params: OdometryParams, context: BackendContext) -> None:
        from kiss_icp.config import load_config
        from kiss_icp.kiss_icp import KissICP

        cfg = load_config(None)
        cfg.data.max_range = params.max_range_m
        cfg.data.min_range = params.min_range_m
        cfg.data.deskew = False
        cfg.mapping.voxel_size = params.voxel_size_m
        cfg.mapping.max_points_per_voxel = params.max_points_per_voxel
        cfg.registration.max_num_iterations = params.max_iterations
        if _THREADS_FIXED and _THREADS_FIXED[0] != params.threads:
            import logging

            logging.getLogger(__name__).warning(
                "kiss-icp threads already fixed to %d in this process; odometry.threads=%d is ignored",
                _THREADS_FIXED[0], params.threads)
        _THREADS_FIXED[:] = _THREADS_FIXED or [params.threads]
        cfg.registration.max_num_threads = _THREADS_FIXED[0]
        cfg.adaptive_threshold.initial_threshold = params.initial_threshold_m
        cfg.adaptive_threshold.min_motion_th = params.min_motion_m
        self.odo = KissICP(cfg)
        self.body_T_lidar = np.asarray(context.body_T_lidar, np.float64)
        self.lidar_T_body = inv(self.body_T_lidar)
        # seed: the body twist expressed in the sensor frame (adjoint of lidar_T_body), per second
        self.twist_lidar = self._to_lidar_twist(np.asarray(context.seed_twist, np.float64))
        self.period_s = float(context.scan_period_s)
        self.last_t_ref_ns: int | None = None

    def _to_lidar_twist(self, twist_body: np.ndarray) -> np.ndarray:
        delta_body = se3_exp(twist_body[None, :])[0]
        return se3_log((self.lidar_T_body @ delta_body @ self.body_T_lidar)[None])[0]

    def register(self, points: ScanPoints) -> np.ndarray:
        """Deskew with the current twist, predict with it over the actual time step, register; world_T_body."""
        t_ref = points.t_ref_ns
        dt_s = self.period_s if self.last_t_ref_ns is None else (t_ref - self.last_t_ref_ns) / NS_PER_S
        self.odo.last_delta = se3_exp((self.twist_lidar * dt_s)[None])[0]
        cloud = deskew_by_time(points.xyz, points.t_ns, constant_twist(t_ref, self.twist_lidar))
        self.odo.register_frame(np.ascontiguousarray(cloud), np.array([]))
        if self.last_t_ref_ns is not None and dt_s > 0:
            self.twist_lidar = se3_log(np.asarray(self.odo.last_delta)[None])[0] / dt_s
        self.last_t_ref_ns = t_ref
        return np.asarray(self.body_T_lidar @ self.odo.last_pose @ self.lidar_T_body)
