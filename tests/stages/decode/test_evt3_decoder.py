"""Evt3Decoder: real ROS 2 fixture sums, exact round trips, packet-split invariance, corruption quarantine."""

from pathlib import Path

import numpy as np
import pytest

from stages.decode.codecs.evt3 import (
    REASON_BEFORE_FIRST_TIME_HIGH,
    REASON_OUT_OF_BOUNDS,
    REASON_TIME_HIGH_CORRUPT,
    Evt3Chunk,
    Evt3Decoder,
    Evt3FormatError,
)
from stages.simulate.evt3_encoder import corrupt_time_high, encode_evt3, split_packets, word_times_us
from tests.helpers.evt3_streams import H, W, synthetic_bursts

REPO_ROOT = Path(__file__).resolve().parents[3]
EVENT_PACKET_MSG = REPO_ROOT / "schemas" / "msg" / "event_camera_msgs" / "msg" / "EventPacket.msg"
TICK_US = 4096
ROLLOVER_US = 1 << 24


def _read_event_packets(bag_dir: Path) -> list[np.ndarray]:
    """EventPacket.events (uint8) of every message, in bag order."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(EVENT_PACKET_MSG.read_text(), "event_camera_msgs/msg/EventPacket"))
    packets = []
    with AnyReader([bag_dir], default_typestore=store) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            assert msg.encoding == "evt3" and (msg.width, msg.height) == (W, H)
            packets.append(np.asarray(msg.events))
    return packets


def _decode_all(dec: Evt3Decoder, packets) -> list[Evt3Chunk]:
    return [dec.feed(pk) for pk in packets] + [dec.flush()]


def _cat(chunks: list[Evt3Chunk], field: str) -> np.ndarray:
    """Concatenated column `field` of the clean stream, or of the quarantine for "q_<field>"."""
    if field.startswith("q_"):
        return np.concatenate([getattr(c.quarantine, field[2:]) for c in chunks])
    return np.concatenate([getattr(c, field) for c in chunks])


def _triggers(rng: np.random.Generator, n: int, t0_us: int, t1_us: int):
    t = np.sort(rng.integers(t0_us, t1_us, n))
    return t, rng.integers(0, 2, n).astype(np.uint8), rng.integers(0, 16, n).astype(np.uint8)


@pytest.fixture(scope="module")
def stream():
    """Events + 300 triggers from 16.70 s to 52.9 s (3 roll-overs of 2^24 us), quiet from 30.0 s to 31.5 s."""
    rng = np.random.default_rng(20240601)
    t, x, y, p = synthetic_bursts(rng, 50_000, 16_700_000, 52_900_000)
    quiet = (t >= 30_000_000) & (t < 31_500_000)
    t, x, y, p = t[~quiet], x[~quiet], y[~quiet], p[~quiet]
    tt, te, ti = _triggers(rng, 300, 16_700_000, 52_900_000)
    words = encode_evt3(t, x, y, p, tt, te, ti)
    return dict(t=t, x=x, y=y, p=p, tt=tt, te=te, ti=ti, words=words)


def test_real_fixture_reference_sums(fixtures_dir):
    packets = _read_event_packets(fixtures_dir / "evt3_ros2_db3_hd_trigger")
    assert len(packets) == 105
    chunks = _decode_all(Evt3Decoder(W, H), packets)
    t, x, y, p = (_cat(chunks, f).astype(np.int64) for f in ("t_us", "x", "y", "p"))
    tt, te, ti = (_cat(chunks, f).astype(np.int64) for f in ("trig_t_us", "trig_edge", "trig_id"))
    assert t.size == 82_469
    assert int((t * 1000).sum()) == 1_222_326_831_810_000
    assert int(x.sum()) == 42_078_718
    assert int(y.sum()) == 31_656_267
    assert int(p.sum()) == 41_439
    assert tt.size == 2
    assert int((tt * 1000).sum()) == 29_096_982_000
    assert int(te.sum()) == 1 and int(ti.sum()) == 0
    assert np.all(np.diff(t) >= 0)
    assert _cat(chunks, "q_t_us").size == 0 and not any(c.quarantine.spans for c in chunks)
    assert sum(c.n_others for c in chunks) > 0 and sum(c.n_continued for c in chunks) > 0
    assert sum(c.n_unknown for c in chunks) == 0


def test_round_trip_exact_through_three_rollovers(stream):
    dec = Evt3Decoder(W, H)
    chunks = _decode_all(dec, [stream["words"]])
    for ours, truth in (("t_us", "t"), ("x", "x"), ("y", "y"), ("p", "p")):
        np.testing.assert_array_equal(_cat(chunks, ours), stream[truth])
    for ours, truth in (("trig_t_us", "tt"), ("trig_edge", "te"), ("trig_id", "ti")):
        np.testing.assert_array_equal(_cat(chunks, ours), stream[truth])
    assert sum(c.n_rollovers for c in chunks) == 3
    assert _cat(chunks, "q_t_us").size == 0 and not any(c.quarantine.spans for c in chunks)
    assert _cat(chunks, "t_us").dtype == np.int64 and _cat(chunks, "x").dtype == np.uint16
    assert dec.system_type == 0


def test_packet_splits_match_one_buffer(stream):
    words = stream["words"]
    one = _decode_all(Evt3Decoder(W, H), [words])
    by_time = split_packets(words, word_times_us(words), time_slice_us=2_000, max_packet_bytes=4_096)
    rng = np.random.default_rng(7)
    cuts = np.sort(rng.choice(np.arange(1, words.size), size=3_000, replace=False))
    arbitrary = [a.tobytes() for a in np.split(words, cuts)]  # as bytes, cutting inside vector runs
    assert len(by_time) > 1_000
    for packets in (by_time, arbitrary):
        chunks = _decode_all(Evt3Decoder(W, H), packets)
        for f in ("t_us", "x", "y", "p", "trig_t_us", "trig_edge", "trig_id"):
            np.testing.assert_array_equal(_cat(chunks, f), _cat(one, f))


def test_monitoring_and_unknown_words_are_counted_and_skipped(stream):
    words = stream["words"]
    rng = np.random.default_rng(3)
    at = np.sort(rng.choice(words.size, 500, replace=False))
    # OTHERS + CONTINUED_12 + CONTINUED_4 triplets, and padding code 0x9 words
    extra = np.stack(
        [np.full(500, 0xE014), np.full(500, 0xF015), np.full(500, 0x7000), np.full(500, 0x9ABC)], 1
    )
    noisy = np.insert(words, np.repeat(at, 4), extra.ravel().astype(np.uint16))
    chunks = _decode_all(Evt3Decoder(W, H), [noisy])
    np.testing.assert_array_equal(_cat(chunks, "t_us"), stream["t"])
    np.testing.assert_array_equal(_cat(chunks, "x"), stream["x"])
    assert chunks[0].n_others == 500 and chunks[0].n_continued == 1_000 and chunks[0].n_unknown == 500


def test_cold_camera_corruption_is_quarantined_not_mistimed(stream):
    words, t, x = stream["words"], stream["t"], stream["x"]
    wt = word_times_us(words)
    s0, s1 = np.searchsorted(wt, [20_000_000, 25_000_000])
    bad = corrupt_time_high(words, np.random.default_rng(11), int(s0), int(s1 - s0))
    th = (bad[s0:s1] & 0xFFF)[(bad[s0:s1] >> 12) == 0x8].astype(np.int64)
    assert np.count_nonzero(np.diff(th) < -10) > 300  # a trusting decoder would roll over >60 times a second

    chunks = _decode_all(Evt3Decoder(W, H), split_packets(bad, wt, time_slice_us=5_000))
    ct, cx, qt, qx = (_cat(chunks, f) for f in ("t_us", "x", "q_t_us", "q_x"))
    # nothing lost: every event is clean or quarantined; clean = truth minus one contiguous block
    assert ct.size + qt.size == t.size and qt.size > 0
    i0 = int(np.flatnonzero(ct[: t.size] != t[: ct.size])[0])
    np.testing.assert_array_equal(ct[:i0], t[:i0])
    np.testing.assert_array_equal(ct[i0:], t[i0 + qt.size :])
    np.testing.assert_array_equal(cx, np.concatenate([x[:i0], x[i0 + qt.size :]]))
    np.testing.assert_array_equal(qx, x[i0 : i0 + qt.size])
    assert np.all(_cat(chunks, "q_reason") == REASON_TIME_HIGH_CORRUPT)
    # the block is the corrupted 5 s, widened by at most the tick before it and the re-lock ticks after it
    t_block = t[i0 : i0 + qt.size]
    assert t_block[0] >= 20_000_000 - TICK_US and t_block[-1] < 25_000_000 + 5 * TICK_US
    assert np.count_nonzero((t >= 20_000_000) & (t < 25_000_000)) <= qt.size
    # one span, carried across packets, whose time bounds contain the quarantined events
    spans = [s for c in chunks for s in c.quarantine.spans]
    assert {(s.stream_word_start, s.reason) for s in spans} == {
        (spans[0].stream_word_start, "time_high_jump")
    }
    closed = [s for s in spans if not s.open]
    assert (
        len(closed) == 1 and s0 - 200 <= spans[0].stream_word_start <= s0 <= s1 <= closed[0].stream_word_stop
    )
    assert closed[0].t_lo_us <= t_block[0] and t_block[-1] <= closed[0].t_hi_us
    assert sum(s.n_events for s in spans) == qt.size
    # triggers: clean ones exact, the rest quarantined
    tt = stream["tt"]
    ctt, qtt = _cat(chunks, "trig_t_us"), _cat(chunks, "q_trig_t_us")
    assert ctt.size + qtt.size == tt.size and qtt.size > 0
    assert np.isin(ctt, tt).all() and not np.isin(ctt, tt[(tt >= 20_000_000) & (tt < 25_000_000)]).any()


def test_isolated_spurious_advance_is_caught_by_lag_one_confirmation(stream):
    words = stream["words"].copy()
    code = words >> 12
    th_at = np.flatnonzero(code == 0x8)
    events_after = np.add.reduceat(((code >= 0x2) & (code <= 0x5)).astype(np.int64), th_at)
    k = th_at[2000 + np.flatnonzero(events_after[2000:] > 0)[0]]  # a TIME_HIGH with events behind it
    words[k] = 0x8000 | ((int(words[k]) + 3) & 0xFFF)  # +3 ticks passes the step test; the next TH is +1
    chunks = _decode_all(Evt3Decoder(W, H, max_time_high_jumps=4), [words])
    ct, qt = _cat(chunks, "t_us"), _cat(chunks, "q_t_us")
    assert ct.size + qt.size == stream["t"].size and qt.size > 0
    assert np.isin(ct, stream["t"]).all()  # no clean event carries a time that is not its own
    i0 = int(np.flatnonzero(ct[: stream["t"].size] != stream["t"][: ct.size])[0])
    np.testing.assert_array_equal(ct[i0:], stream["t"][i0 + qt.size :])
    assert (stream["t"][i0 + qt.size - 1] - stream["t"][i0]) < 6 * TICK_US


def test_events_before_first_time_high_are_quarantined():
    head = np.array(
        [0x0005, 0x2000 | 7, 0x3000 | 100, 0x4000 | 0b101], dtype=np.uint16
    )  # y=5; x=7; x=100,102
    body = encode_evt3(np.array([5_000_000]), np.array([9]), np.array([6]), np.array([1]), [], [], [])
    c = Evt3Decoder(W, H).feed(np.concatenate([head, body]))
    qu = c.quarantine
    np.testing.assert_array_equal(qu.x, [7, 100, 102])
    assert np.all(qu.reason == REASON_BEFORE_FIRST_TIME_HIGH) and np.all(qu.span == 0)
    assert len(qu.spans) == 1 and qu.spans[0].reason == "before_first_time_high"
    assert (qu.spans[0].word_start, qu.spans[0].word_stop, qu.spans[0].n_events) == (0, 4, 3)
    assert c.t_us.size == 0  # the one real event is tentative until the stream ends or a TIME_HIGH agrees


def test_out_of_bounds_events_are_quarantined_with_their_time(stream):
    chunks = _decode_all(Evt3Decoder(640, 480), [stream["words"]])
    inside = (stream["x"] < 640) & (stream["y"] < 480)
    np.testing.assert_array_equal(_cat(chunks, "t_us"), stream["t"][inside])
    np.testing.assert_array_equal(_cat(chunks, "q_t_us"), stream["t"][~inside])
    assert np.all(_cat(chunks, "q_reason") == REASON_OUT_OF_BOUNDS) and np.all(_cat(chunks, "q_span") == -1)


def test_system_type_bit_is_not_part_of_y():
    words = encode_evt3(
        np.array([100, 5000]), np.array([3, 4]), np.array([700, 700]), np.array([0, 1]), [], [], []
    )
    words[(words >> 12) == 0] |= 0x0800
    dec = Evt3Decoder(W, H)
    c = _decode_all(dec, [words])
    np.testing.assert_array_equal(_cat(c, "y"), [700, 700])
    assert dec.system_type == 1


def test_odd_byte_count_raises_and_leaves_state_untouched(stream):
    dec = Evt3Decoder(W, H)
    raw = stream["words"][:1000].tobytes()
    with pytest.raises(Evt3FormatError, match="2001 bytes"):
        dec.feed(raw + b"\x00")
    with pytest.raises(Evt3FormatError):
        dec.feed(np.frombuffer(raw[:7], dtype=np.uint8))
    chunks = _decode_all(dec, [raw, stream["words"][1000:]])
    np.testing.assert_array_equal(_cat(chunks, "t_us"), stream["t"])


def test_dense_vector_rows_more_events_than_words():
    rows = np.arange(0, 720, 3)
    t = np.repeat(7_000_000 + 50 * np.arange(rows.size), W)
    x = np.tile(np.arange(W), rows.size).astype(np.uint16)
    y = np.repeat(rows, W).astype(np.uint16)
    p = np.repeat(rows % 2, W).astype(np.uint8)
    words = encode_evt3(t, x, y, p, [], [], [])
    assert t.size > 10 * words.size  # full VECT_12 masks: the clean buffers must grow inside a packet
    for packets in ([words], np.array_split(words, 7)):
        chunks = _decode_all(Evt3Decoder(W, H), packets)
        np.testing.assert_array_equal(_cat(chunks, "t_us"), t)
        np.testing.assert_array_equal(_cat(chunks, "x"), x)
        np.testing.assert_array_equal(_cat(chunks, "y"), y)


def test_many_separate_glitches_in_one_packet(stream):
    words = stream["words"].copy()
    th_at = np.flatnonzero((words >> 12) == 0x8)
    hit = th_at[np.linspace(1_000, th_at.size - 1_000, 40).astype(np.int64)]
    words[hit] = 0x8000 | ((words[hit].astype(np.int64) + 2048) & 0xFFF)  # 40 lone spurious TIME_HIGHs
    c = _decode_all(Evt3Decoder(W, H), [words])
    spans = c[0].quarantine.spans
    assert len(spans) == 40 and all(not s.open for s in spans)
    key = lambda t, x, y: (t << 22) | (x.astype(np.int64) << 11) | y  # noqa: E731
    truth = key(stream["t"], stream["x"], stream["y"])
    clean = key(_cat(c, "t_us"), _cat(c, "x"), _cat(c, "y"))
    assert clean.size + _cat(c, "q_t_us").size == truth.size
    assert np.isin(clean, truth).all() and np.all(np.diff(_cat(c, "t_us")) >= 0)


def test_empty_packets_change_nothing(stream):
    words = stream["words"]
    packets = [b"", words[:5000], np.zeros(0, np.uint16), words[5000:], b""]
    chunks = _decode_all(Evt3Decoder(W, H), packets)
    np.testing.assert_array_equal(_cat(chunks, "t_us"), stream["t"])
    assert chunks[0].n_words == 0 and chunks[0].t_us.size == 0
