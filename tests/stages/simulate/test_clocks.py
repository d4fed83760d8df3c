"""Device clock model: exact invertible maps, skew/drift statistics, jitter, host latency, Ouster clock."""

import numpy as np
import pytest

from stages.simulate.clocks import (
    DEFAULT_CLOCKS,
    ClockParams,
    DeviceClock,
    PulseLockedClock,
    host_record_latency_ns,
)

S = 1_000_000_000


def test_round_trip_within_1ns_and_monotonic():
    p = ClockParams(123_456_789_012, 80.0, 0.01, 5_000.0)
    c = DeviceClock(p, seed=3, t_start_ns=-3 * S, t_end_ns=1200 * S)
    rng = np.random.default_rng(0)
    t = np.sort(rng.integers(-10 * S, 1210 * S, 200_000))  # includes extrapolation beyond the knots
    d = c.to_device(t)
    assert d.dtype == np.int64
    assert np.abs(c.to_main(d) - t).max() <= 1
    assert np.all(np.diff(d) >= 0)
    dk, tk = c.knots()
    assert dk.dtype == np.int64 and tk.dtype == np.int64 and dk.size == tk.size == 1204
    np.testing.assert_array_equal(c.to_device(tk), dk)
    np.testing.assert_array_equal(c.to_main(dk), tk)


def test_offset_and_skew_follow_the_parameters():
    p = ClockParams(5_000_000_000, -80.0, 0.0, 0.0)
    c = DeviceClock(p, seed=1, t_start_ns=-3 * S, t_end_ns=600 * S)
    assert int(c.to_device(np.array([0]))[0]) == p.offset_ns
    d = c.to_device(np.array([0, 600 * S]))
    assert (d[1] - d[0]) - 600 * S == pytest.approx(-80e-6 * 600 * S, abs=2)
    # span that does not contain main 0 still honours offset at 0 by extension
    c2 = DeviceClock(p, seed=1, t_start_ns=100 * S, t_end_ns=200 * S)
    assert int(c2.to_device(np.array([0]))[0]) == pytest.approx(p.offset_ns, abs=2)


def test_random_walk_drift_statistics_and_determinism():
    p = ClockParams(0, 10.0, 0.01, 0.0)
    c = DeviceClock(p, seed=11, t_start_ns=0, t_end_ns=20_000 * S)
    dk, tk = c.knots()
    skew = (np.diff(dk) / np.diff(tk) - 1) * 1e6
    steps = np.diff(skew)
    assert np.std(steps) == pytest.approx(0.01, rel=0.05)
    assert abs(skew[0] - 10.0) < 1e-3
    same = DeviceClock(p, seed=11, t_start_ns=0, t_end_ns=20_000 * S)
    np.testing.assert_array_equal(same.knots()[0], dk)
    other = DeviceClock(p, seed=12, t_start_ns=0, t_end_ns=20_000 * S)
    assert not np.array_equal(other.knots()[0], dk)
    np.testing.assert_allclose(c.skew_ppm(tk[:-1]), (np.diff(dk) / np.diff(tk) - 1) * 1e6, atol=2e-3)


def test_skew_is_bounded_and_parameters_validated():
    with pytest.raises(ValueError, match="skew_ppm"):
        ClockParams(0, 120.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="must be >= 0"):
        ClockParams(0, 10.0, -1.0, 0.0)
    c = DeviceClock(ClockParams(0, 99.9, 1.0, 0.0), seed=2, t_start_ns=0, t_end_ns=5000 * S)
    dk, tk = c.knots()
    assert np.abs((np.diff(dk) / np.diff(tk) - 1) * 1e6).max() <= 100.0 + 1e-3
    with pytest.raises(ValueError, match="greater"):
        DeviceClock(ClockParams(0, 0.0, 0.0, 0.0), seed=0, t_start_ns=5, t_end_ns=5)


def test_observe_edges_adds_the_configured_jitter():
    c = DeviceClock(ClockParams(7 * S, 30.0, 0.0, 20_000.0), seed=4, t_start_ns=0, t_end_ns=2000 * S)
    t = np.arange(0, 2000 * S, 10_000_000, dtype=np.int64)
    err = c.observe_edges(t, np.random.default_rng(5)) - c.to_device(t)
    assert np.std(err) == pytest.approx(20_000.0, rel=0.03)
    assert abs(np.mean(err)) < 500


def test_default_clocks_cover_the_rig_and_jitter_floors():
    assert set(DEFAULT_CLOCKS) == {"event_camera_0", "event_camera_1", "cam0", "cam1", "imu", "lidar", "host"}
    floors = {
        "event_camera_0": 5e3,
        "event_camera_1": 5e3,
        "cam0": 20e3,
        "cam1": 20e3,
        "imu": 10e3,
        "lidar": 10e3,
    }
    for name, floor in floors.items():
        assert DEFAULT_CLOCKS[name].jitter_ns >= floor
    host = DEFAULT_CLOCKS["host"]
    assert 1.6e18 < host.offset_ns < 1.9e18
    c = DeviceClock(host, seed=0, t_start_ns=-3 * S, t_end_ns=600 * S)
    t = np.arange(-3 * S, 600 * S, 777_777_777, dtype=np.int64)
    assert np.abs(c.to_main(c.to_device(t)) - t).max() <= 1


def test_host_record_latency_is_ms_with_a_heavy_tail():
    lat = host_record_latency_ns(200_000, np.random.default_rng(1))
    assert lat.dtype == np.int64 and lat.min() > 0
    assert 2e6 < np.median(lat) < 5e6
    assert np.quantile(lat, 0.995) > 15e6
    assert 0.02 <= (lat > 10e6).mean() <= 0.04  # 2 % stalls plus the lognormal tail


def test_pulse_locked_clock_puts_pulses_on_whole_seconds():
    osc = DeviceClock(
        ClockParams(123_400_000_000, 50.0, 0.0, 0.0), seed=0, t_start_ns=-5 * S, t_end_ns=100 * S
    )
    sec = np.array([0, 1, 2, 4, 5, 6])  # second 3 missed
    jitter = np.array([3_000, -2_000, 1_000, 0, 4_000, -1_000])
    clk = PulseLockedClock(osc, sec * S + jitter, sec)
    c = clk.second_offset
    assert c == 123 + 0  # round(123.4 s) at the first pulse
    d = clk.to_device(sec * S + jitter)
    np.testing.assert_array_equal(d, (sec + c) * S)
    # between pulses the oscillator runs: 0.5 s after pulse 1 the timestamp advanced 0.5 s * (1 + 50 ppm)
    half = clk.to_device(np.array([S + jitter[1] + S // 2]))[0]
    assert half - (1 + c) * S == pytest.approx(0.5e9 * (1 + 50e-6), abs=2)
    # before the lock it is the oscillator
    assert clk.to_device(np.array([-2 * S]))[0] == osc.to_device(np.array([-2 * S]))[0]
    _, locked = clk.time_status(np.array([-S, 0, S // 2]))
    np.testing.assert_array_equal(locked, [False, False, True])
    t = np.array([S // 3, 2 * S + S // 7, 5 * S + S // 2])
    assert np.abs(clk.to_main(clk.to_device(t)) - t).max() <= 1
