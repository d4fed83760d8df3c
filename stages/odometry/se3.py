"""SE(3) / SO(3) exponential and logarithm, vectorised over a leading axis (float64 numpy).

Poses are 4x4 `a_T_b` (maps points in b to a). Twists are 6-vectors [rho (m), phi (rad)]: translation part
first, rotation vector last; `exp(xi)` is the matrix exponential of the twist's se(3) matrix.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def hat(phi: np.ndarray) -> np.ndarray:
    """(N,3) -> (N,3,3) skew-symmetric matrices."""
    out = np.zeros(phi.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -phi[..., 2], phi[..., 1]
    out[..., 1, 0], out[..., 1, 2] = phi[..., 2], -phi[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -phi[..., 1], phi[..., 0]
    return out


def _left_jacobian(phi: np.ndarray) -> np.ndarray:
    """(N,3) rotation vectors -> (N,3,3) SO(3) left Jacobians V (t = V rho)."""
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    k = hat(phi)
    k2 = k @ k
    small = theta < 1e-6
    th = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    b = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (th - np.sin(th)) / th**3)
    return np.eye(3) + a * k + b * k2


def so3_log(R: np.ndarray) -> np.ndarray:
    """(N,3,3) rotations -> (N,3) rotation vectors (rad)."""
    return np.asarray(Rotation.from_matrix(R).as_rotvec())


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """(N,3) rotation vectors (rad) -> (N,3,3) rotations."""
    return np.asarray(Rotation.from_rotvec(phi).as_matrix())


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """(N,6) twists [rho, phi] -> (N,4,4) poses."""
    xi = np.asarray(xi, np.float64).reshape(-1, 6)
    out = np.tile(np.eye(4), (xi.shape[0], 1, 1))
    out[:, :3, :3] = so3_exp(xi[:, 3:])
    out[:, :3, 3] = np.einsum("nij,nj->ni", _left_jacobian(xi[:, 3:]), xi[:, :3])
    return out


def se3_log(T: np.ndarray) -> np.ndarray:
    """(N,4,4) poses -> (N,6) twists [rho, phi]."""
    T = np.asarray(T, np.float64).reshape(-1, 4, 4)
    phi = so3_log(T[:, :3, :3])
    rho = np.linalg.solve(_left_jacobian(phi), T[:, :3, 3][..., None])[..., 0]
    return np.concatenate([rho, phi], axis=1)


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of (...,4,4) rigid transforms."""
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply one (4,4) transform to (N,3) points."""
    return np.asarray(p @ T[:3, :3].T + T[:3, 3])
