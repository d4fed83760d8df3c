"""Kalman/RTS clock fit, and the end-to-end numpy-level sync of a simulated 20-minute recording."""

import time
from dataclasses import dataclass

import numpy as np
import pytest

from schemas.units import NS_PER_MS, NS_PER_S
from stages.clock_sync import coded_pps, kalman, pulses
from stages.simulate.clocks import DEFAULT_CLOCKS, ClockParams, DeviceClock, host_record_latency_ns
from stages.simulate.teensy import LineEdges, teensy_edges

US = 1_000


def _affine(n=200, skew_ppm=80.0, dev0=754_000_000_000, seconds=None):
    s = np.arange(n, dtype=np.int64) if seconds is None else seconds
    t = s * NS_PER_S
    d = dev0 + t + np.rint(t * skew_ppm * 1e-6).astype(np.int64)
    return d, t


def test_defaults_are_the_paper_table():
    assert kalman.KF_DEFAULTS["imu"].r_var_s2 == pytest.approx(1e-6)
    assert kalman.KF_DEFAULTS["imu"].q_diag == (1e-8, 1e-10)
    assert kalman.KF_DEFAULTS["flir"].r_var_s2 == pytest.approx(25e-6)
    assert kalman.KF_DEFAULTS["flir"].q_diag == (1e-10, 1e-13)
    assert kalman.KF_DEFAULTS["event"].r_var_s2 == pytest.approx(1e-10)
    assert kalman.KF_DEFAULTS["event"].q_diag == (1e-10, 1e-13)
    assert kalman.KF_DEFAULTS["system"].r_var_s2 == pytest.approx(625e-6)
    assert kalman.KF_DEFAULTS["system"].q_diag == (1e-6, 1e-9)


def test_exact_affine_clock_is_recovered_to_the_ns():
    d, t = _affine(300, skew_ppm=-80.0)
    fit = kalman.fit_clock_kind(d, t, "event")
    assert fit.skew.mean() == pytest.approx(1 / (1 - 80e-6) - 1, rel=1e-5)
    probe_t = np.arange(-2 * NS_PER_S, 301 * NS_PER_S, 123_456_789, dtype=np.int64)
    probe_d = d[0] + probe_t + np.rint(probe_t * -80e-6).astype(np.int64)
    mapped, extrap = fit.map(probe_d)
    assert np.abs(mapped - probe_t).max() <= 2
    np.testing.assert_array_equal(extrap, (probe_d < d[0]) | (probe_d > d[-1]))
    qa = fit.qa()
    assert qa["drift_ppm"] == pytest.approx(-80.0, abs=1e-3)
    assert qa["residual_rms_ns"] < 1.0 and qa["n_rejected"] == 0 and qa["missed_seconds"] == 0


def test_unix_epoch_device_times_keep_ns_precision():
    d, t = _affine(600, skew_ppm=7.0, dev0=1_760_000_123_456_789_012)
    fit = kalman.fit_clock(d, t, r_var_s2=1e-12, q_diag=(1e-16, 1e-19))
    mapped, _ = fit.map(d[::7] + 333_333_333)
    truth = t[::7] + np.rint(333_333_333 / (1 + 7e-6)).astype(np.int64)
    assert np.abs(mapped - truth).max() <= 3


def test_gate_rejects_outliers_only_after_gate_after_pulses():
    d, t = _affine(120)
    d = d.copy()
    d[10] += 2 * NS_PER_MS  # before the gate is active: absorbed
    d[60] += 2 * NS_PER_MS  # 200 sigma for the event filter: rejected
    fit = kalman.fit_clock_kind(d, t, "event")
    assert fit.rejected[60] and not fit.rejected[10]
    assert fit.rejected.sum() == 1
    assert fit.qa()["n_rejected"] == 1
    # the rejected pulse does not pull the smoothed map
    mapped, _ = fit.map(np.array([d[60] - 2 * NS_PER_MS]))
    assert abs(int(mapped[0]) - int(t[60])) < 5 * US


def test_map_bounds_and_input_validation():
    d, t = _affine(50)
    fit = kalman.fit_clock_kind(d, t, "imu")
    with pytest.raises(ValueError, match="outside the pulse span"):
        fit.map(np.array([d[-1] + 11 * NS_PER_S]))
    _, extrap = fit.map(np.array([d[-1] + 9 * NS_PER_S]))
    assert extrap[0]
    assert not fit.in_range(np.array([d[0] - 2 * NS_PER_S]), max_extrapolation_ns=NS_PER_S)[0]
    with pytest.raises(ValueError, match="at least 2"):
        kalman.fit_clock(d[:1], t[:1], 1e-6, (1e-8, 1e-10))
    with pytest.raises(ValueError, match="strictly increasing"):
        kalman.fit_clock(np.array([1, 2, 3]), np.array([0, 0, 1]), 1e-6, (1e-8, 1e-10))
    with pytest.raises(ValueError, match="unknown clock filter kind"):
        kalman.fit_clock_kind(d, t, "gps")


# ---------------------------------------------------------------- end-to-end 20-minute recording ---

T0_NS = -3 * NS_PER_S
T1_NS = 20 * 60 * NS_PER_S
MISSED = [2, 100, 258, 600, 1001]
LATE_START_NS = 100_300 * NS_PER_MS  # event_camera_1 starts mid-block
IMU_GAP = (700 * NS_PER_S, 730 * NS_PER_S)  # 30 s without IMU messages
DRIFT = 0.005  # ppm / sqrt(s)
NEAR_GRID_SPURIOUS = (600_001_500_000, 600_011_500_000)  # 1.5 ms after the missed PPS of second 600
# Assigned pulses: 1200 PPS minus 5 missed, and event_camera_0 + a spurious plain pulse on the empty slot of
# second 600; event_camera_1 sees seconds 101.. (3 missed); the IMU loses its 30 s gap; FLIR the PPS of
# second 0 (the first frame has no previous state).
EXPECTED_ASSIGNED = {"event_camera_0": 1196, "event_camera_1": 1096, "imu": 1165, "cam0": 1194}


@dataclass
class Sensor:
    clock: DeviceClock
    decode: coded_pps.PulseDecode
    fit: kalman.ClockFit
    t_start_ns: int
    truth_ok: bool
    sync_s: float


def _clock(name: str, skew_ppm: float, seed: int) -> DeviceClock:
    p = DEFAULT_CLOCKS[name]
    return DeviceClock(ClockParams(p.offset_ns, skew_ppm, DRIFT, p.jitter_ns), seed, T0_NS, T1_NS)


def _trigger_events(line: LineEdges, clock: DeviceClock, rng, t_start_ns: int, leading: int, extra=()):
    """EVT3-like trigger edges of the EVENT line, plus ``extra`` (rise, fall) main-ns pulses."""
    keep = line.rise_ns >= t_start_ns
    rise = np.concatenate([line.rise_ns[keep], [p[0] for p in extra]]).astype(np.int64)
    fall = np.concatenate([line.fall_ns[keep], [p[1] for p in extra]]).astype(np.int64)
    rise_us = clock.observe_edges(rise, rng) // US
    fall_us = clock.observe_edges(fall, rng) // US
    t = np.concatenate([rise_us, fall_us])
    edge = np.concatenate([np.full(rise_us.size, leading), np.full(fall_us.size, 1 - leading)]).astype(
        np.int8
    )
    order = np.argsort(t, kind="stable")
    return t[order], edge[order], np.zeros(t.size, np.int8)


def _vectornav(line: LineEdges, clock: DeviceClock, host: DeviceClock, rng):
    edge_dev = clock.observe_edges(line.rise_ns, rng)
    d0 = int(clock.to_device(np.array([T0_NS]))[0])
    ts = d0 + np.arange((T1_NS - T0_NS) // 2_500_000, dtype=np.int64) * 2_500_000
    j = np.searchsorted(edge_dev, ts, side="right") - 1
    tsi = np.where(j >= 0, ts - edge_dev[np.clip(j, 0, None)], 0)
    t_main = clock.to_main(ts)
    keep = (t_main < IMU_GAP[0]) | (t_main >= IMU_GAP[1])
    record = host.to_device(t_main) + host_record_latency_ns(ts.size, rng)
    return ts[keep], tsi[keep], record[keep]


def _flir(e: dict[str, LineEdges], clock: DeviceClock, exposure_us: np.ndarray, rng):
    trig = e["RGB_L"].rise_ns
    start_dev = clock.observe_edges(trig, rng)
    end_main = trig + exposure_us * US
    line = e["RGB_1HZ"]
    k = np.searchsorted(line.rise_ns, end_main, side="right") - 1
    high = (k >= 0) & (end_main < line.fall_ns[np.clip(k, 0, None)])
    status = (high.astype(np.uint8) << 2) | rng.integers(0, 2, trig.size).astype(np.uint8)
    return start_dev + exposure_us * US, exposure_us, status


def _right_seconds(dec: coded_pps.PulseDecode, clock: DeviceClock) -> bool:
    """Every assigned pulse is within 2 ms (the decoder's grid tolerance) of its second's true PPS."""
    ok = dec.assigned
    err = clock.to_main(dec.t_dev_ns[ok]) - dec.second[ok] * NS_PER_S
    return bool(np.abs(err).max() < 2 * NS_PER_MS)


@pytest.fixture(scope="module")
def rig():
    rng = np.random.default_rng(2024)
    trig_t = np.arange(0, T1_NS, 10 * NS_PER_MS, dtype=np.int64)
    exposure_us = rng.integers(500, 8_000, trig_t.size)
    # spurious pulses: event line (short widths), IMU line, and on RGB_1HZ placed over a frame's exposure end
    flir_spur = np.array([50_300, 333_440, 901_770]) * NS_PER_MS
    flir_spur = flir_spur + exposure_us[flir_spur // (10 * NS_PER_MS)] * US - NS_PER_MS
    spurious = {
        "EVENT": np.array([40_500, 257_400, 555_555, 1_100_900]) * NS_PER_MS,
        "IMU": np.array([70_400, 256_600, 888_100]) * NS_PER_MS,
        "RGB_1HZ": flir_spur,
    }
    e = teensy_edges(
        T0_NS, T1_NS, missed_seconds=MISSED, spurious_edges_ns=spurious, spurious_width_ns=3 * NS_PER_MS
    )
    host = DeviceClock(DEFAULT_CLOCKS["host"], 7, T0_NS, T1_NS)
    out: dict[str, Sensor] = {}

    clk = _clock("event_camera_0", 80.0, 1)
    trig = _trigger_events(e["EVENT"], clk, rng, T0_NS, leading=0, extra=[NEAR_GRID_SPURIOUS])
    t = time.perf_counter()
    rise, width = pulses.event_pulses(*trig)
    dec = coded_pps.decode_width_coded(rise, width)
    fit = kalman.fit_clock_kind(*dec.accepted(), "event")
    out["event_camera_0"] = Sensor(clk, dec, fit, T0_NS, _right_seconds(dec, clk), time.perf_counter() - t)

    # event_camera_1: starts mid-block, other polarity; coarse times from the host clock of its messages
    clk = _clock("event_camera_1", -80.0, 2)
    trig = _trigger_events(e["EVENT"], clk, rng, LATE_START_NS, leading=1)
    t = time.perf_counter()
    rise, width = pulses.event_pulses(*trig)
    approx = clk.to_main(rise) + rng.normal(30e6, 200e6, rise.size).astype(np.int64)
    dec = coded_pps.decode_width_coded(rise, width, approx_t_ns=approx)
    fit = kalman.fit_clock_kind(*dec.accepted(), "event")
    out["event_camera_1"] = Sensor(
        clk, dec, fit, LATE_START_NS, _right_seconds(dec, clk), time.perf_counter() - t
    )

    clk = _clock("imu", -80.0, 3)
    ts, tsi, record = _vectornav(e["IMU"], clk, host, rng)
    t = time.perf_counter()
    edges = pulses.imu_edges(ts, tsi)
    dec = coded_pps.decode_split_coded(edges)
    d, m = dec.accepted()
    fit = kalman.fit_clock_kind(d, m, "imu")
    host_fit = kalman.fit_host_clock(pulses.host_edge_times(record, ts, tsi, d), m)
    out["imu"] = Sensor(clk, dec, fit, T0_NS, _right_seconds(dec, clk), time.perf_counter() - t)
    out["host"] = Sensor(host, dec, host_fit, T0_NS, True, 0.0)

    clk = _clock("cam0", 80.0, 4)
    cam_time, expo, status = _flir(e, clk, exposure_us, rng)
    t = time.perf_counter()
    dec = coded_pps.decode_split_coded(pulses.flir_edges(cam_time, expo, status))
    fit = kalman.fit_clock_kind(*dec.accepted(), "flir")
    out["cam0"] = Sensor(clk, dec, fit, 0, _right_seconds(dec, clk), time.perf_counter() - t)
    return out


def _rms_error_ns(s: Sensor, step_ns: int = 100 * NS_PER_MS) -> np.ndarray:
    grid = np.arange(s.t_start_ns, T1_NS, step_ns, dtype=np.int64)
    mapped, _ = s.fit.map(s.clock.to_device(grid))
    return mapped - grid


@pytest.mark.parametrize("name", ["event_camera_0", "event_camera_1", "imu", "cam0"])
def test_e2e_no_pulse_on_a_wrong_second(rig, name):
    s = rig[name]
    assert s.truth_ok
    assert s.decode.assigned.sum() == EXPECTED_ASSIGNED[name]


@pytest.mark.parametrize(
    "name, bound_us", [("event_camera_0", 20), ("event_camera_1", 20), ("imu", 100), ("cam0", 200)]
)
def test_e2e_mapping_accuracy(rig, name, bound_us):
    err = _rms_error_ns(rig[name])
    rms_us = float(np.sqrt(np.mean(err.astype(np.float64) ** 2))) / US
    print(f"{name}: RMS mapping error {rms_us:.2f} us (bound {bound_us} us), sync {rig[name].sync_s:.3f} s")
    assert rms_us <= bound_us


def test_e2e_host_clock_median_error(rig):
    err = _rms_error_ns(rig["host"])
    med_ms = float(np.median(np.abs(err))) / NS_PER_MS
    print(f"host: median |error| {med_ms:.3f} ms")
    assert med_ms <= 5.0


def test_e2e_faults_show_in_the_counts(rig):
    ev0 = rig["event_camera_0"].decode
    c = ev0.counts()
    assert c["bad_code"] == 4  # the 3 ms spurious trigger pulses
    np.testing.assert_array_equal(ev0.missed_seconds(), [s for s in MISSED if s != 600])
    # the plain-width spurious pulse took the empty slot of second 600; the 5-sigma gate rejects it
    fit0 = rig["event_camera_0"].fit
    assert fit0.qa()["n_rejected"] == 1
    np.testing.assert_array_equal(fit0.t_ns[fit0.rejected], [600 * NS_PER_S])

    imu = rig["imu"].decode
    assert imu.counts()["off_grid"] == 3
    gap = np.arange(IMU_GAP[0] // NS_PER_S, IMU_GAP[1] // NS_PER_S)
    np.testing.assert_array_equal(imu.missed_seconds(), np.union1d(MISSED, gap))

    cam = rig["cam0"].decode
    assert cam.counts()["off_grid"] == 4  # three captured spurious pulses, the unpaired code edge of s=0
    np.testing.assert_array_equal(cam.missed_seconds(), MISSED)

    ev1 = rig["event_camera_1"].decode
    first = ev1.second[ev1.assigned].min()
    assert first == 101  # back-filled from the block-1 run down to the first recorded pulse
    for name in ("event_camera_1", "imu", "cam0", "host"):
        qa = rig[name].fit.qa()
        assert qa["n_rejected"] == 0
        assert qa["missed_seconds"] == rig[name].decode.missed_seconds().size


def test_e2e_drift_qa(rig):
    assert rig["event_camera_0"].fit.qa()["drift_ppm"] == pytest.approx(80.0, abs=1.0)
    assert rig["imu"].fit.qa()["drift_ppm"] == pytest.approx(-80.0, abs=1.0)
