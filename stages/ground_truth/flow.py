"""Ego-motion (static-scene) optical flow from a depth image and two camera poses.

A pixel (u, v) with depth z (rectified camera at time t0) is the point P = z K^-1 [u, v, 1]; in the camera at t1
it is P' = cam1_T_cam0 P and lands at pi(K P'). The flow is (u', v') - (u, v), forward, in pixels; NaN where there
is no depth or P' is behind the camera (z' <= min_z). Targets outside the image are kept (as the reference).
"""

from __future__ import annotations

import numpy as np


def ego_flow(depth_m: np.ndarray, K: np.ndarray, cam1_T_cam0: np.ndarray, min_z: float = 0.2) -> np.ndarray:
    """(H,W) float depth (NaN/inf/0 = none) -> (H,W,2) float32 flow px (NaN = none)."""
    h, w = depth_m.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = np.asarray(depth_m, np.float64)
    ok = np.isfinite(z) & (z > 0)
    z = np.where(ok, z, 0.0)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    R, t = cam1_T_cam0[:3, :3], cam1_T_cam0[:3, 3]
    x1 = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
    y1 = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
    z1 = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
    ok &= z1 > min_z
    z1 = np.where(ok, z1, 1.0)
    flow = np.stack([K[0, 0] * x1 / z1 + K[0, 2] - u, K[1, 1] * y1 / z1 + K[1, 2] - v], axis=-1)
    flow[~ok] = np.nan
    return flow.astype(np.float32)
