"""Single-pass numba kernel of `kalman.ClockFit.map`: the same float operations in the same order, so the result
is bit-identical, at a few ns per sample instead of about a hundred (it walks the pulse segments along the
input, O(N + K) for time-sorted samples such as event streams; unsorted input falls back to binary search).

Semantics (ClockFit.map): segment ``j = clip(searchsorted(knots, tau, "right") - 1, 0, K - 2)``, fraction
``clip((tau - knots[j]) / span[j], 0, 1)``, offset and skew interpolated in the segment, correction
``rint((offset + skew * tau * 1e-9) * 1e9)`` ns; extrapolated outside ``[knots[0], knots[-1]]``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from schemas.units import NS_PER_S
from stages.clock_sync.kalman import ClockFit


@njit(cache=True)
def _segment(knots: np.ndarray, x: int, j: int) -> int:
    """Largest j with knots[j] <= x, clipped to [0, K-2]; starts from the previous segment `j`."""
    last = knots.size - 2
    if x >= knots[j] and (j == last or x < knots[j + 1]):
        return j
    if j < last and x >= knots[j + 1] and (j + 1 == last or x < knots[j + 2]):
        return j + 1
    lo, hi = 0, knots.size  # first index with knots[i] > x
    while lo < hi:
        mid = (lo + hi) // 2
        if knots[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return min(max(lo - 1, 0), last)


@njit(cache=True)
def _map(tau: np.ndarray, knots: np.ndarray, offset: np.ndarray, skew: np.ndarray,
         out: np.ndarray, extrapolated: np.ndarray) -> None:
    j = 0
    first, last = knots[0], knots[knots.size - 1]
    for i in range(tau.size):
        x = tau[i]
        j = _segment(knots, x, j)
        span = np.float64(knots[j + 1] - knots[j])
        frac = min(max(np.float64(x - knots[j]) / span, 0.0), 1.0)
        off = offset[j] + frac * (offset[j + 1] - offset[j])
        sk = skew[j] + frac * (skew[j + 1] - skew[j])
        corr = np.rint((off + sk * (np.float64(x) * 1e-9)) * NS_PER_S)
        out[i] = x + np.int64(corr)
        extrapolated[i] = x < first or x > last


def map_fit(fit: ClockFit, t_dev_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(main int64 ns, extrapolated bool) of (N,) device ns, exactly as ``fit.map`` (no bound check here)."""
    tau = np.ascontiguousarray(np.asarray(t_dev_ns, dtype=np.int64) - fit.t_dev_ref_ns)
    knots = np.ascontiguousarray(fit.t_dev_ns - fit.t_dev_ref_ns)
    out = np.empty(tau.size, dtype=np.int64)
    extrapolated = np.empty(tau.size, dtype=np.bool_)
    _map(tau, knots, np.ascontiguousarray(fit.offset_s), np.ascontiguousarray(fit.skew), out, extrapolated)
    return out + np.int64(fit.t_ref_ns), extrapolated
