"""Whole-trajectory smoothing: IMU rotation (gyro between scans, bias estimated) and a position smoother.

Rotations (`imu_rotations`): with measured orientations Z_i (from registration) and gyro increments G_i between
consecutive scans (body frame, IMU rotated by body_T_imu), solve for corrections delta_i (R_i = Z_i exp(delta_i))
and a constant gyro bias b minimising
    sum |delta_i|^2 / sigma_r^2 + sum |delta_{i+1} - A_i^T delta_i - log(A_i^T G_i) + dt_i b|^2 / sigma_g^2,
A_i = Z_i^T Z_{i+1} (first order in delta and b; two Gauss-Newton rounds). Positions (`smooth_positions`): the
least-squares fit to the measured positions (sigma_p) under a white-jerk prior (third divided
differences, sigma_j m/s^3). Both are sparse linear solves over the whole trajectory.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from schemas.units import NS_PER_S
from stages.odometry.se3 import so3_exp, so3_log


def gyro_increments(t_ns: np.ndarray, imu_t_ns: np.ndarray, gyro_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation increments (N-1,3,3) body_i_R_body_{i+1} integrated from the gyro (rad/s, body frame) between
    consecutive times t_ns (N,) (rates linearly interpolated at the ends, midpoint rule), and a (N-1,) bool that
    is False where the IMU does not cover the interval (a gap over 50 ms)."""
    out = np.tile(np.eye(3), (t_ns.size - 1, 1, 1))
    ok = np.ones(t_ns.size - 1, bool)
    for i in range(t_ns.size - 1):
        a, b = int(t_ns[i]), int(t_ns[i + 1])
        inner = np.flatnonzero((imu_t_ns > a) & (imu_t_ns < b))
        if a < imu_t_ns[0] or b > imu_t_ns[-1]:
            ok[i] = False
            continue
        ts = np.concatenate([[a], imu_t_ns[inner], [b]])
        if np.diff(ts).max() > 50_000_000:
            ok[i] = False
        w = np.column_stack([np.interp(ts, imu_t_ns, gyro_body[:, k]) for k in range(3)])
        R = np.eye(3)
        for k in range(ts.size - 1):
            R = R @ so3_exp((0.5 * (w[k] + w[k + 1]) * ((ts[k + 1] - ts[k]) / NS_PER_S))[None])[0]
        out[i] = R
    return out, ok


def imu_rotations(t_ns: np.ndarray, R_meas: np.ndarray, G: np.ndarray, ok: np.ndarray, sigma_r: float,
                  sigma_g: float, rounds: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Corrected rotations (N,3,3) and the gyro bias (3,) rad/s (see the module docstring)."""
    n = t_ns.size
    dt = np.diff(t_ns).astype(np.float64) / NS_PER_S
    R = R_meas.copy()
    bias = np.zeros(3)
    idx = np.flatnonzero(ok)
    m_idx = idx.size
    prior_rows = np.arange(3 * n)
    g_rows = 3 * n + np.arange(3 * m_idx)
    for _ in range(rounds):
        A = np.swapaxes(R[:-1], 1, 2) @ R[1:]
        e = so3_log(np.swapaxes(A, 1, 2) @ G)[idx]
        # prior: delta_i relative to the current R; R_i exp(m_i) = Z_i
        m = so3_log(np.swapaxes(R, 1, 2) @ R_meas)
        At = np.swapaxes(A[idx], 1, 2)  # (M,3,3) A_i^T
        k3 = np.arange(3)
        rows = [prior_rows, g_rows,
                np.repeat(g_rows, 3),
                g_rows]
        cols = [prior_rows, (3 * (idx + 1))[:, None].repeat(3, 1).ravel() + np.tile(k3, m_idx),
                (3 * idx[:, None, None] + k3[None, None, :]).repeat(3, 1).ravel(),
                np.tile(3 * n + k3, m_idx)]
        vals = [np.full(3 * n, 1.0 / sigma_r), np.full(3 * m_idx, 1.0 / sigma_g), (-At / sigma_g).ravel(),
                np.repeat(dt[idx] / sigma_g, 3)]
        J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(3 * n + 3 * m_idx, 3 * n + 3))
        rhs = np.concatenate([m.ravel() / sigma_r, e.ravel() / sigma_g])
        x = spsolve((J.T @ J).tocsc(), J.T @ rhs)
        delta = x[:3 * n].reshape(n, 3)
        R = R @ so3_exp(delta)
        G = G @ so3_exp(-(dt[:, None] * x[3 * n:][None, :]))
        bias = bias + x[3 * n:]
    return R, bias


def _divided_difference(t_s: np.ndarray, order: int) -> sp.csr_matrix:
    """(N-order, N) sparse operator of the order-th divided difference (times t_s (N,) s, non-uniform)."""
    n = t_s.size
    D = sp.identity(n, format="csr")
    for k in range(1, order + 1):
        span = t_s[k:] - t_s[:-k]
        m = n - k
        i = np.arange(m)
        step = sp.csr_matrix((np.concatenate([-1.0 / span, 1.0 / span]), (np.concatenate([i, i]),
                              np.concatenate([i, i + 1]))), shape=(m, m + 1))
        D = step @ D
    return D * float(np.prod(np.arange(1, order + 1)))


def smooth_positions(t_ns: np.ndarray, p_meas: np.ndarray, sigma_p: float, sigma_j: float) -> np.ndarray:
    """(N,3) positions fitted to p_meas (noise sigma_p m) under a white-jerk prior (third derivative, sigma_j
    m/s^3 per knot): constant acceleration (a steady turn, a steady brake) is not penalised."""
    n = t_ns.size
    if n < 4:
        return p_meas.copy()
    t = (t_ns - t_ns[0]).astype(np.float64) / NS_PER_S
    D = _divided_difference(t, 3)
    H = sp.identity(n, format="csc") / sigma_p**2 + (D.T @ D) / sigma_j**2
    return np.column_stack([spsolve(H.tocsc(), p_meas[:, k] / sigma_p**2) for k in range(3)])
