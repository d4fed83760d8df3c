"""Small numba kernels on (N, 3) point arrays, used instead of numpy `@` in the sensor models.

A numba loop rather than BLAS: OpenBLAS threads stall behind spinning worker threads of open3d.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def transform_points(points: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(N,3) float64 rot @ p + trans for points (N,3), rot (3,3), trans (3,); zeros(3) to only rotate.

    A numba loop rather than `@`: OpenBLAS threads stall behind spinning worker threads of open3d."""
    out = np.empty((points.shape[0], 3))
    for i in range(points.shape[0]):
        for r in range(3):
            out[i, r] = (rot[r, 0] * points[i, 0] + rot[r, 1] * points[i, 1] + rot[r, 2] * points[i, 2]
                         + trans[r])
    return out


@njit(cache=True)
def dot_rows(vectors: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(N,) float64 dot products of rows of vectors (N,3) with direction (3,)."""
    out = np.empty(vectors.shape[0])
    for i in range(vectors.shape[0]):
        out[i] = vectors[i, 0] * direction[0] + vectors[i, 1] * direction[1] + vectors[i, 2] * direction[2]
    return out
