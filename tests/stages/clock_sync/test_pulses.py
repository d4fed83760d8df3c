"""Per-sensor pulse extraction: event trigger polarity/pairing, FLIR line edges, VectorNav SyncIn, Ouster."""

from pathlib import Path

import numpy as np
import pytest

from schemas.units import NS_PER_MS, NS_PER_S
from stages.clock_sync.pulses import (
    detect_leading_edge,
    event_pulses,
    flir_edges,
    host_edge_times,
    imu_edges,
    ouster_pulses,
)
from stages.simulate.clocks import ClockParams, DeviceClock, PulseLockedClock
from stages.simulate.teensy import teensy_edges

US = 1_000


def _trigger_stream(
    leading: int, seconds: int = 40, t0_us: int = 5_000_000, drop_trailing: int | None = None
):
    e = teensy_edges(0, seconds * NS_PER_S)["EVENT"]
    rise_us = t0_us + e.rise_ns // US
    fall_us = t0_us + e.fall_ns // US
    if drop_trailing is not None:
        fall_us = np.delete(fall_us, drop_trailing)
    t = np.concatenate([rise_us, fall_us])
    edge = np.concatenate([np.full(rise_us.size, leading), np.full(fall_us.size, 1 - leading)])
    order = np.argsort(t, kind="stable")
    return t[order], edge[order].astype(np.int8), e


@pytest.mark.parametrize("leading", [0, 1])
def test_event_pulses_detects_either_polarity_and_pairs_widths(leading):
    t, edge, e = _trigger_stream(leading)
    assert detect_leading_edge(t, edge) == leading
    rise, width = event_pulses(t, edge, np.zeros(t.size, np.int8))
    np.testing.assert_array_equal(rise, 5_000_000 * US + e.rise_ns)
    np.testing.assert_array_equal(width, e.width_ns)
    # forcing the wrong convention pairs trailing edges with the next pulse: widths near a second
    _, wrong = event_pulses(t, edge, np.zeros(t.size, np.int8), leading_edge=1 - leading)
    assert np.all(wrong[:-1] > 900 * NS_PER_MS)


def test_event_pulses_dedups_selects_channel_and_flags_missing_trailing_edges():
    t, edge, e = _trigger_stream(0, drop_trailing=10)
    # duplicate a leading edge, and add a second channel with unrelated edges
    t = np.insert(t, 4, t[4])
    edge = np.insert(edge, 4, edge[4])
    ids = np.zeros(t.size, np.int8)
    t_other = np.arange(3) * 123_457 + 5_000_000
    t_all = np.concatenate([t, t_other])
    e_all = np.concatenate([edge, np.array([1, 0, 1], np.int8)])
    id_all = np.concatenate([ids, np.full(3, 3, np.int8)])
    rise, width = event_pulses(t_all, e_all, id_all)
    assert rise.size == 40
    assert width[10] == -1  # its trailing edge was lost
    np.testing.assert_array_equal(np.delete(width, 10), np.delete(e.width_ns, 10))
    r3, _ = event_pulses(t_all, e_all, id_all, channel=3, leading_edge=1)
    assert r3.size == 2


def test_leading_edge_undecidable_raises():
    with pytest.raises(ValueError, match="leading_edge"):
        detect_leading_edge(np.array([0, 500_000, 1_000_000, 1_500_000]), np.array([0, 1, 0, 1]))
    with pytest.raises(ValueError, match="leading_edge"):
        detect_leading_edge(np.array([5]), np.array([1]))


def test_event_polarity_on_the_real_trigger_bag(fixtures_dir: Path, tmp_path: Path):
    """The real EVT3 bag (event_camera_codecs test data): edge 0 is followed by edge 1 after 2 ms."""
    evt3 = pytest.importorskip("evt3")
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    repo = Path(__file__).resolve().parents[3]
    ts = get_typestore(Stores.ROS2_HUMBLE)
    msg = (repo / "schemas/msg/event_camera_msgs/msg/EventPacket.msg").read_text()
    ts.register(get_types_from_msg(msg, "event_camera_msgs/msg/EventPacket"))
    payload = bytearray()
    with AnyReader([fixtures_dir / "evt3_ros2_db3_hd_trigger"], default_typestore=ts) as reader:
        for conn, _, raw in reader.messages():
            payload += bytes(reader.deserialize(raw, conn.msgtype).events)
    raw_file = tmp_path / "trig.raw"
    raw_file.write_bytes(b"% evt 3.0\n% format EVT3;height=720;width=1280\n% end\n" + bytes(payload))
    _, trig = evt3.decode_file_with_triggers(str(raw_file))
    t_us = np.asarray(trig.timestamp, dtype=np.int64)
    edge = np.asarray(trig.value)
    assert int(t_us.sum()) * US == 29_096_982_000  # PROVENANCE.md reference sum
    assert detect_leading_edge(t_us, edge) == 0
    rise, width = event_pulses(t_us, edge, np.asarray(trig.id))
    np.testing.assert_array_equal(rise, [14_547_491 * US])
    np.testing.assert_array_equal(width, [2_000 * US])


def _flir_frames(exposure_us: np.ndarray, seconds: int = 30):
    e = teensy_edges(0, seconds * NS_PER_S)
    trig = e["RGB_L"].rise_ns
    line = e["RGB_1HZ"]
    end = trig + exposure_us * US
    k = np.searchsorted(line.rise_ns, end, side="right") - 1
    high = (k >= 0) & (end < line.fall_ns[np.clip(k, 0, None)])
    return trig, end, high, line


def test_flir_edges_use_line2_rises_at_exposure_start():
    rng = np.random.default_rng(0)
    offset = 3_600 * NS_PER_S
    exposure = rng.integers(200, 9_000, 3000)
    trig, end, high, line = _flir_frames(exposure)
    status = (high.astype(np.uint8) << 2) | rng.integers(0, 4, trig.size).astype(np.uint8) | 0b1000
    edges = flir_edges(offset + end, exposure, status)
    # frame 0 (high) has no known previous state, so the PPS at second 0 is not an edge
    np.testing.assert_array_equal(edges, offset + line.rise_ns[1:])
    with pytest.raises(ValueError, match="strictly increasing"):
        flir_edges(np.array([3, 2]), np.array([1, 1]), np.array([0, 4]))
    with pytest.raises(ValueError, match="differ in length"):
        flir_edges(np.array([3, 4]), np.array([1]), np.array([0, 4]))


def _vectornav(edge_dev: np.ndarray, t0: int, n: int, period: int = 2_500_000):
    ts = t0 + np.arange(n, dtype=np.int64) * period
    j = np.searchsorted(edge_dev, ts, side="right") - 1
    tsi = np.where(j >= 0, ts - edge_dev[np.clip(j, 0, None)], 0)
    return ts, tsi


def test_imu_edges_are_exact_not_sample_quantised():
    rng = np.random.default_rng(1)
    e = teensy_edges(0, 60 * NS_PER_S)["IMU"].rise_ns
    edge_dev = 905 * NS_PER_S + e + rng.integers(-10_000, 10_000, e.size)
    ts, tsi = _vectornav(edge_dev, 905 * NS_PER_S - 2 * NS_PER_S + 1_234_567, 400 * 62)
    got = imu_edges(ts, tsi)
    np.testing.assert_array_equal(got, edge_dev)
    # dropped samples, including the first samples after some edges, do not move or lose edges
    keep = np.ones(ts.size, bool)
    keep[rng.choice(ts.size, ts.size // 4, replace=False)] = False
    np.testing.assert_array_equal(imu_edges(ts[keep], tsi[keep]), edge_dev)


def test_host_edge_times_take_the_latency_floor():
    rng = np.random.default_rng(2)
    e = teensy_edges(0, 30 * NS_PER_S)["IMU"].rise_ns
    edge_dev = 905 * NS_PER_S + e
    ts, tsi = _vectornav(edge_dev, 905 * NS_PER_S - NS_PER_S, 400 * 31)
    host0 = 1_760_000_000 * NS_PER_S
    latency = rng.lognormal(np.log(3e6), 0.5, ts.size).astype(np.int64)
    record = host0 + (ts - 905 * NS_PER_S) + latency
    got = host_edge_times(record, ts, tsi, imu_edges(ts, tsi))
    err = got - (host0 + e)
    assert np.all(err > 0) and np.all(err < 2_000_000)
    first_sample_err = np.median(latency)  # what using one record time per edge would cost
    assert np.median(err) < first_sample_err / 2


def test_ouster_pulses_with_and_without_coarse_times():
    rng = np.random.default_rng(3)
    osc = DeviceClock(
        ClockParams(120_250_000_000, -60.0, 0.002, 10_000.0),
        seed=5,
        t_start_ns=-10 * NS_PER_S,
        t_end_ns=300 * NS_PER_S,
    )
    sec = np.setdiff1d(np.arange(0, 300), [50])
    pulse_t = sec * NS_PER_S + rng.integers(-10_000, 10_000, sec.size)
    clk = PulseLockedClock(osc, pulse_t, sec)
    poll_t = np.arange(-8 * NS_PER_S, 299 * NS_PER_S, NS_PER_S) + rng.integers(0, NS_PER_S, 307)
    poll_t = np.sort(poll_t)
    ts, locked = clk.time_status(poll_t)
    approx = poll_t + rng.normal(3e6, 20e6, poll_t.size).astype(np.int64)
    res = ouster_pulses(ts, locked, approx)
    assert res.second_offset == clk.second_offset
    assert res.n_polls_rejected == 0
    np.testing.assert_array_equal(res.t_dev_ns, (res.second + clk.second_offset) * NS_PER_S)
    assert set(res.second.tolist()) <= set(range(0, 300))
    # the first locked poll is < 1 s after second 0's pulse here, so the reference assumption holds too
    assert ouster_pulses(ts, locked).second_offset == clk.second_offset
    # mapping Ouster timestamps (after lock) to main: error within skew * 1 s + jitter
    t = np.arange(NS_PER_S // 2, 299 * NS_PER_S, 7_777_777, dtype=np.int64)
    err = res.to_main(clk.to_device(t)) - t
    assert np.abs(err).max() < 130_000
    with pytest.raises(ValueError, match="sync_pulse_locked"):
        ouster_pulses(ts[:3], np.zeros(3, bool))
