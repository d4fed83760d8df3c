"""The body twist at the first scan, from the VectorNav IMU integrated from a standstill before it.

kiss-icp (and any ICP from an identity guess) fails silently when a sequence starts at speed (kiss-icp#151); its
prior `last_delta` is seeded with this twist. IMU samples (specific force m/s^2, angular rate rad/s, IMU frame)
are rotated into the body frame with `body_T_imu`; a standstill is `standstill_s` of samples with gyro norm
below `gyro_still_radps` and a specific force whose per-axis std is below `accel_still_mps2`
and whose norm is within `gravity_tol_mps2` of standard gravity (constant acceleration also gives a constant
specific force; its norm tells them apart). From the last one
before the first scan, orientation is integrated from the gyro (gravity direction from the standstill mean) and
velocity from the gravity-compensated specific force, up to the first scan's time.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from schemas.units import NS_PER_S
from stages.odometry.se3 import so3_exp

ACCEL = ("accel_x_mps2", "accel_y_mps2", "accel_z_mps2")
STANDARD_GRAVITY = 9.80665
GYRO = ("gyro_x_radps", "gyro_y_radps", "gyro_z_radps")


def imu_arrays(imu: pa.Table, body_T_imu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t_ns (N,) int64 sorted, specific force (N,3) and angular rate (N,3), both in the body frame."""
    t = imu.column("t_ns").to_numpy().astype(np.int64)
    order = np.argsort(t, kind="stable")
    R = np.asarray(body_T_imu, np.float64)[:3, :3]
    acc = np.column_stack([imu.column(c).to_numpy() for c in ACCEL])[order] @ R.T
    gyr = np.column_stack([imu.column(c).to_numpy() for c in GYRO])[order] @ R.T
    return t[order], acc, gyr


def seed_twist_from_imu(t_ns: np.ndarray, acc: np.ndarray, gyr: np.ndarray, t_first_ns: int,
                        standstill_s: float = 0.3, gyro_still_radps: float = 0.01,
                        accel_still_mps2: float = 0.05, gravity_tol_mps2: float = 0.1) -> np.ndarray | None:
    """(6,) body twist [v m/s, w rad/s] at t_first_ns, or None when no standstill precedes it."""
    before = t_ns <= t_first_ns
    t, a, w = t_ns[before], acc[before], gyr[before]
    if t.size < 10:
        return None
    n = max(5, int(round(standstill_s * (t.size - 1) / max((t[-1] - t[0]) / NS_PER_S, 1e-9))))
    n = min(n, t.size)  # a recording whose IMU starts just before the first scan: a shorter standstill
    # sliding windows of n samples: still when the gyro stays low and the specific force is constant
    windows = np.lib.stride_tricks.sliding_window_view(a, n, axis=0)  # (M,3,n)
    gyro_max = np.lib.stride_tricks.sliding_window_view(np.linalg.norm(w, axis=1), n).max(axis=1)
    # a constant specific force is also constant acceleration: require its norm to be gravity's
    level = np.abs(np.linalg.norm(windows.mean(axis=2), axis=1) - STANDARD_GRAVITY) < gravity_tol_mps2
    still = (gyro_max < gyro_still_radps) & (windows.std(axis=2).max(axis=1) < accel_still_mps2) & level
    ok = np.flatnonzero(still)
    if ok.size == 0:
        return None
    first = int(ok[-1])
    end = first + n - 1
    f0 = a[first:end + 1].mean(axis=0)
    g = float(np.linalg.norm(f0))
    # world_R_body at the standstill: rotate f0 onto +z (gravity-aligned world, yaw arbitrary)
    z = f0 / g
    axis = np.cross(z, [0.0, 0.0, 1.0])
    ang = np.arctan2(np.linalg.norm(axis), z[2])
    R = so3_exp((axis / max(np.linalg.norm(axis), 1e-12) * ang)[None])[0]
    v = np.zeros(3)
    gravity = np.array([0.0, 0.0, g])
    for i in range(end, t.size - 1):
        dt = (t[i + 1] - t[i]) / NS_PER_S
        wm = 0.5 * (w[i] + w[i + 1])
        R_next = R @ so3_exp((wm * dt)[None])[0]
        acc_world = 0.5 * (R @ a[i] + R_next @ a[i + 1]) - gravity
        v = v + acc_world * dt
        R = R_next
    dt_tail = (t_first_ns - t[-1]) / NS_PER_S
    v = v + (R @ a[-1] - gravity) * dt_tail
    return np.concatenate([R.T @ v, w[-1]])
