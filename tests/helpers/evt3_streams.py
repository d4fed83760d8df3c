"""Synthetic EVT3 test streams shared by the encoder and decoder tests (HD sensor geometry)."""

from __future__ import annotations

import numpy as np

W, H = 1280, 720


def synthetic_bursts(rng: np.random.Generator, n_bursts: int, t0_us: int, t1_us: int):
    """Time-sorted CD bursts: runs of 1..~15 events on one row, same t and p, x rising by 1-3 px.

    Returns (t_us int64, x uint16, y uint16, p uint8), each (N,).
    """
    t_b = np.sort(rng.integers(t0_us, t1_us, n_bursts))
    length = rng.geometric(0.3, n_bursts)
    burst = np.repeat(np.arange(n_bursts), length)
    steps = rng.integers(1, 4, burst.size)
    cum = np.cumsum(steps)
    start = np.repeat(np.cumsum(length) - length, length)
    x = rng.integers(0, W - 64, n_bursts)[burst] + cum - cum[start]
    y = rng.integers(0, H, n_bursts)[burst]
    p = rng.integers(0, 2, n_bursts)[burst]
    keep = x < W
    return t_b[burst][keep], x[keep].astype(np.uint16), y[keep].astype(np.uint16), p[keep].astype(np.uint8)
