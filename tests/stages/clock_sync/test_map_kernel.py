"""The numba map kernel is bit-identical to `ClockFit.map`; `MainClock` bounds and flags extrapolation."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.units import NS_PER_S
from stages.clock_sync.kalman import fit_clock_kind
from stages.clock_sync.main_clock import MainClock
from stages.clock_sync.map_kernel import map_fit


@pytest.fixture(scope="module")
def fit():
    rng = np.random.default_rng(0)
    s = np.delete(np.arange(400, dtype=np.int64), [8, 258, 259])
    d = 1_760_000_000 * NS_PER_S + s * NS_PER_S + np.rint(
        s * NS_PER_S * -41e-6 + rng.normal(0, 20_000, s.size)).astype(np.int64)
    return fit_clock_kind(d, s * NS_PER_S, "flir")


@pytest.mark.parametrize("case", ["sorted", "random", "knots", "two_pulses"])
def test_kernel_equals_clockfit_map(fit, case):
    rng = np.random.default_rng(1)
    lo, hi = int(fit.t_dev_ns[0]), int(fit.t_dev_ns[-1])
    if case == "sorted":
        x = np.sort(rng.integers(lo - 5 * NS_PER_S, hi + 5 * NS_PER_S, 200_000))
    elif case == "random":
        x = rng.integers(lo - 5 * NS_PER_S, hi + 5 * NS_PER_S, 200_000)
    elif case == "knots":
        x = np.concatenate([fit.t_dev_ns - 1, fit.t_dev_ns, fit.t_dev_ns + 1])[::-1]
    else:
        fit = fit_clock_kind(fit.t_dev_ns[:2], fit.t_ns[:2], "imu")
        x = rng.integers(lo - NS_PER_S, lo + 3 * NS_PER_S, 10_000)
    want, want_extrap = fit.map(x, 10 * NS_PER_S)
    got, got_extrap = map_fit(fit, x)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got_extrap, want_extrap)


def test_main_clock_bounds_and_flags(fit):
    clock = MainClock("cam", fit, 2 * NS_PER_S)
    lo, hi = clock.span_ns()
    x = np.array([lo - 3 * NS_PER_S, lo - NS_PER_S, lo, (lo + hi) // 2, hi + NS_PER_S, hi + 3 * NS_PER_S, hi])
    valid = np.array([True, True, True, False, True, True, True])
    m = clock.map(x, valid)
    np.testing.assert_array_equal(m.ok, [False, True, True, False, True, False, True])
    np.testing.assert_array_equal(m.extrapolated, [False, True, False, False, True, False, False])
    assert np.all(m.t_ns[~m.ok] == -1)
    np.testing.assert_array_equal(m.t_ns[m.ok], fit.map(x[m.ok], 2 * NS_PER_S)[0])
    far = np.array([hi + 100 * NS_PER_S])
    assert clock.map_coarse(far)[0] == fit.map(far, 101 * NS_PER_S)[0][0]
