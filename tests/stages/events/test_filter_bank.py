"""The leaky-integrator bank against its closed form, and its streaming properties (synthetic events).

Closed form (paper appendix): Z_c(t) = alpha_c * sum_{t_i <= t at the pixel} p_i exp(-(t - t_i) / tau_c). The
error is measured relative to the sum of the magnitudes of the terms, alpha_c * sum |p_i| exp(...), the scale
at which float64 can resolve a signed sum at all (where the terms do not cancel that is the plain relative error).
"""

from __future__ import annotations

import numpy as np
import pytest

from schemas.units import NS_PER_MS
from stages.events.filter_bank import FilterBank, exp_neg, tone_map

TAU_NS = np.array([8.0, 18.0, 44.0]) * NS_PER_MS
ALPHA = np.array([0.0247, 0.01105, 0.00454])


def closed_form(t_ns: np.ndarray, pix: np.ndarray, pol: np.ndarray, t_q: int, n_pixels: int) -> tuple[np.ndarray,
                                                                                                         np.ndarray]:
    """(C, P) closed-form bank at t_q over the events with t <= t_q, and the (C, P) sum of |terms|."""
    m = t_ns <= t_q
    dt = (t_q - t_ns[m]).astype(np.float64)  # int64 difference first
    sign = np.where(pol[m] > 0, 1.0, -1.0)
    z = np.zeros((3, n_pixels))
    mag = np.zeros((3, n_pixels))
    for c in range(3):
        w = ALPHA[c] * np.exp(-dt / TAU_NS[c])
        z[c] = np.bincount(pix[m], weights=w * sign, minlength=n_pixels)
        mag[c] = np.bincount(pix[m], weights=w, minlength=n_pixels)
    return z, mag


def random_events(n: int, n_pixels: int, span_ns: int, seed: int = 0, t0_ns: int = 10**12) -> tuple[np.ndarray, ...]:
    """Sorted events with bursts (many at the same pixel and time) and a large absolute time offset."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, span_ns, n)).astype(np.int64) + t0_ns
    t[n // 2: n // 2 + 50] = t[n // 2]  # same-timestamp run
    pix = rng.integers(0, n_pixels, n).astype(np.int32)
    pix[: n // 4] = rng.integers(0, 4, n // 4)  # hot pixels: long event chains
    pol = rng.integers(0, 2, n).astype(np.uint8)
    return t, pix, pol


def max_rel_err(z: np.ndarray, ref: np.ndarray, mag: np.ndarray) -> float:
    ok = mag > 0
    return float(np.max(np.abs(z[ok] - ref[ok]) / mag[ok])) if ok.any() else 0.0


def test_exp_matches_numpy() -> None:
    y = np.concatenate([np.linspace(0, 50, 200_001), np.array([0.0, 1e-12, 699.0, 700.0])])
    ref = np.exp(-y)
    assert np.max(np.abs(exp_neg(y) - ref) / ref) < 3e-14


@pytest.mark.parametrize("chunk", [1, 997, 1 << 20])
def test_streaming_equals_closed_form(chunk: int) -> None:
    n_pix = 64
    t, pix, pol = random_events(20_000, n_pix, 2_000 * NS_PER_MS)
    bank = FilterBank(n_pix, TAU_NS, ALPHA)
    queries = [int(t[5000]), int(t[10_025]), int(t[-1]), int(t[-1]) + 30 * NS_PER_MS]
    worst, pos = 0.0, 0
    for q in queries:
        end = int(np.searchsorted(t, q, side="right"))
        for s in range(pos, end, chunk):
            e = min(s + chunk, end)
            bank.update(t[s:e], pix[s:e], pol[s:e])
        pos = end
        ref, mag = closed_form(t, pix, pol, q, n_pix)
        worst = max(worst, max_rel_err(bank.readout(q), ref, mag))
    assert worst < 1e-9  # the issue asks 1e-6; measured ~1e-14


def test_hot_pixel_plain_relative_error() -> None:
    """A pixel with 5000 same-polarity events: no cancellation, so the plain relative error is bounded too."""
    t = np.cumsum(np.full(5000, 37_123, dtype=np.int64)) + 7 * 10**15  # 7e15 ns: 81 days of absolute time
    bank = FilterBank(1, TAU_NS, ALPHA)
    bank.update(t, np.zeros(t.size, np.int32), np.ones(t.size, np.uint8))
    q = int(t[-1]) + 1234
    ref, _ = closed_form(t, np.zeros(t.size, np.int64), np.ones(t.size, np.uint8), q, 1)
    assert np.max(np.abs(bank.readout(q) - ref) / np.abs(ref)) < 1e-9


def test_isolated_event_decays_exactly() -> None:
    bank = FilterBank(4, TAU_NS, ALPHA)
    bank.update(np.array([10**12]), np.array([2], np.int32), np.array([0], np.uint8))  # one OFF event
    z = bank.readout(10**12 + 8 * NS_PER_MS)
    np.testing.assert_allclose(z[:, 2], -ALPHA * np.exp(-8.0 / np.array([8.0, 18.0, 44.0])), rtol=1e-13)
    assert np.all(z[:, [0, 1, 3]] == 0)


def test_readout_at_event_time_includes_it() -> None:
    bank = FilterBank(1, TAU_NS, ALPHA)
    bank.update(np.array([5 * NS_PER_MS]), np.zeros(1, np.int32), np.ones(1, np.uint8))
    np.testing.assert_array_equal(bank.readout(5 * NS_PER_MS)[:, 0], ALPHA)


def test_linear_in_polarity_and_order_free_at_equal_times() -> None:
    t, pix, pol = random_events(5000, 16, 200 * NS_PER_MS, seed=3)
    q = int(t[-1])
    a, b = FilterBank(16, TAU_NS, ALPHA), FilterBank(16, TAU_NS, ALPHA)
    a.update(t, pix, pol)
    b.update(t, pix, 1 - pol)
    np.testing.assert_allclose(a.readout(q), -b.readout(q), rtol=0, atol=1e-15)
    same = np.full(100, 10**9, dtype=np.int64)
    p1 = np.random.default_rng(1).integers(0, 2, 100).astype(np.uint8)
    c, d = FilterBank(1, TAU_NS, ALPHA), FilterBank(1, TAU_NS, ALPHA)
    c.update(same, np.zeros(100, np.int32), p1)
    d.update(same, np.zeros(100, np.int32), p1[::-1].copy())
    np.testing.assert_allclose(c.readout(10**9), d.readout(10**9), rtol=0, atol=1e-15)


def test_state_is_float64_and_sized_by_the_sensor() -> None:
    bank = FilterBank(320 * 240, TAU_NS, ALPHA)
    assert bank.readout(0).dtype == np.float64
    assert bank.nbytes == 320 * 240 * 4 * 8  # 3 float64 states + 1 int64 time per pixel, nothing per event


def test_tone_map_is_an_odd_power_divided_by_norm() -> None:
    z = np.array([[0.25, -0.25, 0.0, 1e-30], [0.04, -0.04, 0.0, 0.0], [1.0, -1.0, 0.0, 0.0]])
    out, clipped = tone_map(z, (0.4, 0.5, 0.6), (0.5289, 0.3912, 0.2587))
    assert out.dtype == np.float16 and clipped == 0
    ref = np.sign(z) * np.abs(z) ** np.array([[0.4], [0.5], [0.6]]) / np.array([[0.5289], [0.3912], [0.2587]])
    np.testing.assert_allclose(out[:, :3].astype(np.float64), ref[:, :3], rtol=1e-3, atol=0)
    assert out[0, 3] == 0  # 1e-30 ** 0.4 / 0.53 = 2e-12 is below float16 resolution -> exactly 0
    big, clipped = tone_map(np.array([[1e30], [-1e30], [0.0]]), (1.0, 1.0, 1.0), (1.0, 1.0, 1.0))
    assert clipped == 2 and float(big[0, 0]) == 65504.0 and float(big[1, 0]) == -65504.0
