"""Per-point deskew: every point moved from the sensor pose at its own time to the pose at a reference time.

`deskew_by_time(xyz, t_ns, ref_T_at)` returns points in the frame at the reference time: p_ref = ref_T_t p, with
one pose per unique point time (one per column). Motion models: a constant twist (first pass,
`constant_twist`) or a trajectory (refinement: `ref_T_t = inv(world_T_ref) world_T_t`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from schemas.units import NS_PER_S
from stages.odometry.se3 import se3_exp

PoseFn = Callable[[np.ndarray], np.ndarray]


def constant_twist(t_ref_ns: int, twist: np.ndarray) -> PoseFn:
    """ref_T_t (U,4,4) for unique times (U,) int64 ns of a frame moving with constant twist (6,) [v m/s, w rad/s]
    expressed in that frame."""
    xi = np.asarray(twist, np.float64)

    def poses(t_ns: np.ndarray) -> np.ndarray:
        dt = (np.asarray(t_ns, np.int64) - np.int64(t_ref_ns)).astype(np.float64) / NS_PER_S
        return se3_exp(dt[:, None] * xi[None, :])

    return poses


def deskew_by_time(xyz: np.ndarray, t_ns: np.ndarray, ref_T_at: PoseFn) -> np.ndarray:
    """(N,3) points observed at t_ns (N,) int64 -> (N,3) in the reference frame (`ref_T_at(unique times)`)."""
    uniq, inverse = np.unique(t_ns, return_inverse=True)
    poses = ref_T_at(uniq)
    R, p = poses[inverse, :3, :3], poses[inverse, :3, 3]
    return np.asarray(np.einsum("nij,nj->ni", R, xyz) + p)
