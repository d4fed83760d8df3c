"""Whole-trajectory position smoothing without an IMU (with one, `fusion` smooths the whole pose).

`smooth_positions`: the least-squares fit to the measured positions (sigma_p) under a white-jerk prior (third
divided differences, sigma_j m/s^3), a sparse linear solve over the whole trajectory.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from schemas.units import NS_PER_S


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
