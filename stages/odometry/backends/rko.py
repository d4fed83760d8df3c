"""rko-lio backend (`rko_lio.lio.LIO`): LiDAR + the VectorNav IMU on the main clock, scan by scan.

IMU samples (specific force m/s^2, +g on +z at rest as REP-145; angular rate rad/s) go in time order up to each
scan's end, with `extrinsic_imu2base = body_T_imu`; scans go with absolute per-point main ns and
`extrinsic_lidar2base = body_T_lidar`, so `LIO.pose()` is `world_T_body` at the scan end (its latest point
time, our deskew reference). rko-lio deskews internally. Its velocity cannot be primed: a sequence must start at
rest (then `initialization_phase` aligns gravity and estimates biases), else rko-lio under-estimates motion at
first (ECOSYSTEM_NOTES section 2).
"""

from __future__ import annotations

import logging

import numpy as np

from pipeline.errors import OctoError
from stages.odometry.backends.base import BackendContext
from stages.odometry.params import OdometryParams
from stages.odometry.points import ScanPoints
from stages.odometry.seed import imu_arrays

log = logging.getLogger(__name__)
# rko-lio classifies per-point stamps as absolute/relative by heuristics on non-negative ns; main-clock times of
# scans before the Ouster's sync lock (and of the IMU) are negative, so every time given to it is shifted by this
TIME_OFFSET_NS = 1_000 * 1_000_000_000


class RkoBackend:
    """rko-lio driven from the stage (see the module docstring)."""

    name = "rko_lio"

    def __init__(self, params: OdometryParams, context: BackendContext) -> None:
        from rko_lio.config import LIOConfig
        from rko_lio.lio import LIO

        assert context.imu is not None and context.body_T_imu is not None
        self.lio = LIO(LIOConfig(
            deskew=True, max_iterations=min(params.max_iterations, 100), voxel_size=params.voxel_size_m,
            max_range=params.max_range_m, min_range=params.min_range_m,
            max_correspondence_distance=params.max_correspondence_m, max_num_threads=params.threads,
            initialization_phase=params.initialization_phase, max_expected_jerk=params.max_expected_jerk,
            double_downsample=params.double_downsample, min_beta=params.min_beta))
        # IMU in its own frame (rko-lio applies the extrinsic itself)
        self.t_imu, self.acc, self.gyr = imu_arrays(context.imu, np.eye(4))
        self.body_T_imu = np.asarray(context.body_T_imu, np.float64)
        self.body_T_lidar = np.asarray(context.body_T_lidar, np.float64)
        self.next_imu = 0
        self.started = False
        self.last_pose = np.eye(4)

    def register(self, points: ScanPoints) -> np.ndarray:
        """Feed the IMU up to the scan end, register the scan; world_T_body at its end time."""
        t_end = points.t_ref_ns
        if self.started:  # rko-lio drops IMU before the first scan; feed what lies before this scan's end
            stop = int(np.searchsorted(self.t_imu, t_end, side="right"))
            for i in range(self.next_imu, stop):
                self.lio.add_imu_measurement(self.acc[i], self.gyr[i], int(self.t_imu[i]) + TIME_OFFSET_NS,
                                             extrinsic_imu2base=self.body_T_imu)
            self.next_imu = stop
        else:
            self.next_imu = int(np.searchsorted(self.t_imu, t_end, side="right"))
        try:
            self.lio.register_scan(points.xyz, points.t_ns + TIME_OFFSET_NS, extrinsic_lidar2base=self.body_T_lidar,
                                   start_time_ns=points.t_start_ns + TIME_OFFSET_NS,
                                   end_time_ns=t_end + TIME_OFFSET_NS)
        except Exception as err:  # rko-lio raises its own InputError / RuntimeError types on bad scans
            if not self.started:
                raise OctoError(f"rko-lio refused the first scan ({points.scan}): {err}") from None
            log.warning("rko-lio dropped scan %d: %s", points.scan, err)
            return self.last_pose
        self.started = True
        self.last_pose = np.asarray(self.lio.pose(), np.float64)
        return self.last_pose
