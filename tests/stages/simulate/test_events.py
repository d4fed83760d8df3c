"""EventSimulator against analytic truth: a moving sigmoid edge in log intensity, step changes, noise."""

import numpy as np
import pytest

from stages.simulate.events import EventBatch, EventSimulator, log_intensity

W, H = 48, 8  # rows 0..3 brighten as the edge passes (ON), rows 4..7 darken (OFF)
A_LOG, B_LOG = -2.0, 1.7  # log intensity goes from A to A + B across the edge
V_PX_S, WIDTH_PX, X0_PX = 2000.0, 2.0, -5.0
DT_NS = 500_000  # render period
N_RENDERS = 70


def _u(x: np.ndarray | float, t_s: np.ndarray | float) -> np.ndarray:
    return np.asarray((V_PX_S * np.asarray(t_s) - x + X0_PX) / WIDTH_PX)


def _sigmoid(u: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-u))


def _edge_log(t_s: float) -> np.ndarray:
    s = _sigmoid(_u(np.arange(W, dtype=np.float64), t_s))
    on_rows = np.broadcast_to(A_LOG + B_LOG * s, (H // 2, W))
    off_rows = np.broadcast_to(A_LOG + B_LOG * (1.0 - s), (H // 2, W))
    return np.vstack([on_rows, off_rows]).astype(np.float32)


def _run_edge(sim: EventSimulator) -> tuple[EventBatch, list[np.ndarray]]:
    renders = [_edge_log(i * DT_NS * 1e-9) for i in range(N_RENDERS)]
    batches = [sim.step(r, i * DT_NS) for i, r in enumerate(renders)]
    return _concat(batches), renders


def _concat(batches: list[EventBatch]) -> EventBatch:
    fields = EventBatch.__dataclass_fields__
    return EventBatch(*(np.concatenate([getattr(b, f) for b in batches]) for f in fields))


def _sim(seed: int = 3, refractory_ns: int = 0, contrast_sigma: float = 0.03) -> EventSimulator:
    """Noise-free simulator with per-pixel thresholds ~ N(0.2, contrast_sigma)."""
    return EventSimulator(
        W,
        H,
        np.random.default_rng(seed),
        contrast_sigma=contrast_sigma,
        refractory_ns=refractory_ns,
        noise_rate_hz_per_px=0.0,
    )


def test_edge_counts_and_polarity_match_analytic_contrast_change() -> None:
    sim = _sim()
    ev, renders = _run_edge(sim)
    delta = renders[-1].astype(np.float64) - renders[0].astype(np.float64)
    c = np.where(delta > 0, sim.contrast_on, sim.contrast_off)
    expected = np.floor(np.abs(delta) / c).astype(int)
    counts = np.zeros((H, W), int)
    np.add.at(counts, (ev.y, ev.x), 1)
    assert expected.sum() > 5 * W * H  # the edge really crossed several thresholds per pixel
    assert np.abs(counts - expected).max() <= 1
    assert np.mean(counts == expected) > 0.95
    assert np.all(ev.p[ev.y < H // 2] == 1) and np.all(ev.p[ev.y >= H // 2] == 0)
    assert not ev.is_noise.any()


def test_edge_event_times_within_interpolation_error_of_analytic_crossings() -> None:
    sim = _sim()
    ev, renders = _run_edge(sim)
    c_on, c_off = sim.contrast_on, sim.contrast_off
    dt_s = DT_NS * 1e-9
    errors, bounds = [], []
    for y in range(H):
        for x in range(W):
            sel = (ev.y == y) & (ev.x == x)
            t_ev = ev.t_ns[sel]
            k = np.arange(1, t_ev.size + 1)
            ref0 = float(renders[0][y, x])
            if y < H // 2:
                q = (ref0 + k * c_on[y, x] - A_LOG) / B_LOG  # sigmoid value at each crossing
            else:
                q = 1.0 - (ref0 - k * c_off[y, x] - A_LOG) / B_LOG
            u = np.log(q / (1.0 - q))
            t_true_s = (u * WIDTH_PX + x - X0_PX) / V_PX_S
            # Linear interpolation error over the render interval holding the crossing:
            # |dt| <= (dt^2 / 8) max|L_tt| / min|L_t|, L_t = B s'(u) v/w, L_tt = B s''(u) (v/w)^2.
            i = np.floor(t_true_s / dt_s)
            u_a, u_b = _u(x, i * dt_s), _u(x, (i + 1) * dt_s)
            grid = np.linspace(u_a, u_b, 201)
            s = _sigmoid(grid)
            s1_min = (s * (1 - s)).min(axis=0)
            s2_max = np.abs(s * (1 - s) * (1 - 2 * s)).max(axis=0)
            bound_s = np.minimum(dt_s**2 / 8 * s2_max * (V_PX_S / WIDTH_PX) / s1_min, dt_s)
            errors.append(t_ev * 1e-9 - t_true_s)
            bounds.append(bound_s)
    err = np.abs(np.concatenate(errors))
    bound = np.concatenate(bounds)
    assert np.all(err <= bound * 1.01 + 2e-9)
    assert np.median(err) < 0.05 * dt_s


def test_step_change_gives_evenly_spaced_events_in_one_interval() -> None:
    sim = _sim(contrast_sigma=0.0)
    base = np.zeros((H, W), np.float32)
    sim.step(base, 1_000)
    ev = sim.step(base + np.float32(1.05), 1_001_000)  # 5 ON crossings of C = 0.2 per pixel
    assert len(ev) == 5 * W * H
    sel = (ev.x == 3) & (ev.y == 2)
    expected = 1_000 + np.rint(np.arange(1, 6) * 0.2 / 1.05 * 1_000_000).astype(np.int64)
    assert np.abs(ev.t_ns[sel] - expected).max() <= 1
    ev_back = sim.step(base, 2_001_000)  # back down: reference sits at 1.0, crossings at 0.8 .. 0.0
    assert len(ev_back) == 5 * W * H and np.all(ev_back.p == 0)


def test_refractory_drops_events_exactly_like_a_greedy_per_pixel_filter() -> None:
    refractory_ns = 1_500_000
    free, _ = _run_edge(_sim(seed=5))
    limited, _ = _run_edge(_sim(seed=5, refractory_ns=refractory_ns))
    assert 0 < len(limited) < 0.8 * len(free)
    for y in range(H):
        for x in range(W):
            t_free = free.t_ns[(free.y == y) & (free.x == x)]
            kept, last = [], None
            for t in t_free:
                if last is None or t - last >= refractory_ns:
                    kept.append(t)
                    last = t
            t_lim = limited.t_ns[(limited.y == y) & (limited.x == x)]
            np.testing.assert_array_equal(t_lim, kept)
            assert np.all(np.diff(t_lim) >= refractory_ns)


def test_noise_rate_polarity_and_uniformity() -> None:
    rate_hz, w, h, n_steps, step_ns = 5.0, 64, 48, 20, 50_000_000
    sim = EventSimulator(w, h, np.random.default_rng(11), refractory_ns=0, noise_rate_hz_per_px=rate_hz)
    frame = np.full((h, w), -1.0, np.float32)
    sim.step(frame, 0)
    ev = _concat([sim.step(frame, (i + 1) * step_ns) for i in range(n_steps)])
    expected = rate_hz * w * h * n_steps * step_ns * 1e-9
    n = len(ev)
    assert abs(n - expected) < 5 * np.sqrt(expected)
    assert ev.is_noise.all()
    assert abs(ev.p.mean() - 0.5) < 5 * np.sqrt(0.25 / n)
    assert abs(ev.x.mean() - (w - 1) / 2) < 5 * (w / np.sqrt(12)) / np.sqrt(n)
    assert abs(ev.y.mean() - (h - 1) / 2) < 5 * (h / np.sqrt(12)) / np.sqrt(n)
    assert ev.t_ns.min() > 0 and ev.t_ns.max() <= n_steps * step_ns
    per_step = np.bincount((ev.t_ns - 1) // step_ns, minlength=n_steps)
    assert np.all(np.abs(per_step - expected / n_steps) < 5 * np.sqrt(expected / n_steps))
    phase = ((ev.t_ns - 1) % step_ns) / step_ns  # uniform within each interval
    assert abs(phase.mean() - 0.5) < 5 * np.sqrt(1 / 12 / n)


def test_deterministic_for_a_seed_and_sorted() -> None:
    def run(seed: int) -> EventBatch:
        rng = np.random.default_rng(seed)
        sim = EventSimulator(W, H, rng, refractory_ns=200_000, noise_rate_hz_per_px=50.0)
        ev, _ = _run_edge(sim)
        return ev

    a, b, c = run(21), run(21), run(22)
    for field in EventBatch.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert len(a) != len(c) or not np.array_equal(a.t_ns, c.t_ns)
    assert a.t_ns.dtype == np.int64 and a.x.dtype == np.uint16 and a.y.dtype == np.uint16
    assert a.p.dtype == np.uint8 and a.is_noise.dtype == bool
    assert a.is_noise.any() and not a.is_noise.all()
    key = a.t_ns * (W * H) + a.y.astype(np.int64) * W + a.x
    assert np.all(np.diff(key) >= 0)  # sorted by t, then y, then x


def test_first_render_initialises_and_bad_input_raises() -> None:
    sim = _sim()
    assert len(sim.step(_edge_log(0.0), 10)) == 0
    with pytest.raises(ValueError, match="does not increase"):
        sim.step(_edge_log(0.0), 10)
    with pytest.raises(ValueError, match="shape"):
        sim.step(np.zeros((H, W + 1), np.float32), 20)
    with pytest.raises(ValueError, match="NaN"):
        sim.step(np.full((H, W), np.nan, np.float32), 20)
    np.testing.assert_allclose(log_intensity(np.array([0.0, 1.0])), np.log([1e-3, 1.001]), rtol=1e-6)
