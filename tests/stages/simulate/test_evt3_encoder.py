"""encode_evt3 against the independent `evt3` (PyPI, Rust) decoder; packet splitting; TIME_HIGH corruption."""

import evt3
import numpy as np
import pytest

from stages.simulate.evt3_encoder import corrupt_time_high, encode_evt3, split_packets, word_times_us
from tests.helpers.evt3_streams import H, W, synthetic_bursts

TICK_US = 4096


@pytest.fixture(scope="module")
def stream():
    """Events + 400 triggers from 16.70 s to 52.0 s (3 roll-overs of 2^24 us), quiet from 30.0 s to 31.5 s."""
    rng = np.random.default_rng(99)
    t, x, y, p = synthetic_bursts(rng, 60_000, 16_700_000, 52_000_000)
    keep = (t < 30_000_000) | (t >= 31_500_000)
    t, x, y, p = t[keep], x[keep], y[keep], p[keep]
    tt = np.sort(rng.integers(16_700_000, 52_000_000, 400))
    te = rng.integers(0, 2, 400).astype(np.uint8)
    ti = rng.integers(0, 16, 400).astype(np.uint8)
    return dict(t=t, x=x, y=y, p=p, tt=tt, te=te, ti=ti, words=encode_evt3(t, x, y, p, tt, te, ti))


def test_evt3_pypi_decoder_reads_exactly_the_input(stream, tmp_path):
    words = stream["words"]
    ev = evt3.decode_bytes(words.tobytes(), W, H)
    np.testing.assert_array_equal(ev.t.astype(np.int64), stream["t"])
    np.testing.assert_array_equal(ev.x, stream["x"])
    np.testing.assert_array_equal(ev.y, stream["y"])
    np.testing.assert_array_equal(ev.p, stream["p"])
    raw = tmp_path / "stream.raw"
    raw.write_bytes(words.tobytes())
    ev_f, trig = evt3.decode_file_with_triggers(str(raw))
    assert len(ev_f) == stream["t"].size
    np.testing.assert_array_equal(np.asarray(trig.timestamp).astype(np.int64), stream["tt"])
    np.testing.assert_array_equal(np.asarray(trig.value), stream["te"])
    np.testing.assert_array_equal(np.asarray(trig.id), stream["ti"])


def test_word_structure_is_sensor_like(stream):
    words, t = stream["words"], stream["t"]
    code = words >> 12
    th = (words[code == 0x8] & 0xFFF).astype(np.int64)
    t_all = np.concatenate([t, stream["tt"]])
    assert th.size == t_all.max() // 16 - t_all.min() // 16 + 1  # every 16 us, also through the quiet gap
    assert np.all(np.diff(th) % 4096 <= 1)
    assert np.count_nonzero(np.diff(th) == -4095) == 3  # 0xFFF -> 0x000 at 16.78 s, 33.55 s and 50.33 s
    per_tick = np.diff(np.flatnonzero(np.diff(th) != 0))
    assert np.all(per_tick == TICK_US // 16)  # each tick value is sent 256 times
    after_th = code[np.flatnonzero(code[:-1] == 0x8) + 1]
    assert np.all((after_th == 0x6) | (after_th == 0x8))  # a TIME_LOW comes before any event of a new tick
    counts = np.bincount(code, minlength=16)
    assert counts[0x3] > 0 and counts[0x4] > 0 and counts[0x5] > 0 and counts[0x2] > 0
    assert counts[0xA] == stream["tt"].size
    n_cd_words = np.count_nonzero((code >= 0x2) & (code <= 0x5)) + counts[0x0]
    assert n_cd_words < 1.3 * t.size  # vectors: well under the ~2 words/event of ADDR_Y + ADDR_X


def test_order_within_a_timestamp_is_preserved():
    t = np.array([10, 10, 10, 10, 10, 10])
    x = np.array([5, 6, 7, 3, 40, 41])
    y = np.array([2, 2, 2, 2, 9, 9])
    p = np.array([1, 1, 1, 1, 0, 0])
    words = encode_evt3(t, x, y, p, [10], [1], [2])
    ev = evt3.decode_bytes(words.tobytes(), W, H)
    np.testing.assert_array_equal(ev.x, x)
    np.testing.assert_array_equal(ev.y, y)
    np.testing.assert_array_equal(ev.p, p)
    code = words >> 12
    assert list(code) == [0x8, 0x6, 0x0, 0x3, 0x5, 0x2, 0x0, 0x3, 0x5, 0xA]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(t_us=[5, 3]), "decreases at index 1"),
        (dict(x=[2048, 0]), r"x spans \[0, 2048\]"),
        (dict(p=[2, 0]), "p spans"),
        (dict(y=[1]), "shape"),
        (dict(trig_id=[16]), "trig_id spans"),
        (dict(time_high_period_us=48), "power of two"),
    ],
)
def test_bad_input_raises(kwargs, match):
    args = dict(t_us=[1, 2], x=[1, 2], y=[1, 1], p=[0, 1], trig_t_us=[1], trig_edge=[0], trig_id=[0])
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        encode_evt3(**args)


def test_word_times_match_a_reference_walk(stream):
    sub = slice(0, 20_000)
    tt = stream["tt"][stream["tt"] <= stream["t"][sub][-1]]
    words = encode_evt3(
        *(stream[k][sub] for k in "txyp"), tt, stream["te"][: tt.size], stream["ti"][: tt.size]
    )
    expected = np.empty(words.size, dtype=np.int64)
    tick, low, last_th, epoch = 0, 0, None, 0
    for i, w in enumerate(words.tolist()):
        if w >> 12 == 0x8:
            v = w & 0xFFF
            if last_th is not None and v < last_th:
                epoch += 1
            if v != last_th:
                low = 0
            tick, last_th = (epoch << 12) | v, v
        elif w >> 12 == 0x6:
            low = w & 0xFFF
        expected[i] = (tick << 12) | low
    np.testing.assert_array_equal(word_times_us(words), expected)


def test_split_packets_by_time_slice_and_size(stream):
    words = stream["words"]
    wt = word_times_us(words)
    packets = split_packets(words, wt, time_slice_us=1_000, max_packet_bytes=512)
    np.testing.assert_array_equal(np.concatenate(packets), words)
    assert max(pk.nbytes for pk in packets) <= 512
    bounds = np.cumsum([0] + [pk.size for pk in packets])[:-1]
    slot = (wt - wt[0]) // 1_000
    starts_slot = bounds[1:][slot[bounds[1:]] != slot[bounds[1:] - 1]]
    assert starts_slot.size == np.unique(slot).size - 1  # a cut at every slot change
    ends = np.append(bounds[1:], words.size) - 1
    np.testing.assert_array_equal(slot[bounds], slot[ends])  # a packet never spans two slots
    with pytest.raises(ValueError, match="decreases"):
        split_packets(words, wt[::-1].copy(), time_slice_us=1_000)


def test_corrupt_time_high_reproduces_cold_camera_overflows(stream):
    words = stream["words"]
    wt = word_times_us(words)
    s0, s1 = np.searchsorted(wt, [20_000_000, 23_000_000])
    bad = corrupt_time_high(words, np.random.default_rng(5), int(s0), int(s1 - s0))
    changed = np.flatnonzero(bad != words)
    assert changed.min() >= s0 and changed.max() < s1
    assert np.all((words[changed] >> 12) == 0x8) and np.all((bad[changed] >> 12) == 0x8)
    th_in_span = np.count_nonzero((words[s0:s1] >> 12) == 0x8)
    assert changed.size == th_in_span  # every TIME_HIGH of the span is spurious
    off = (bad[changed].astype(np.int64) - words[changed]) % 4096
    assert off.min() >= 64 and off.max() <= 4096 - 64
    # a decoder trusting TIME_HIGH (roll-over when it drops by > 10 ticks) sees hundreds of overflows in 3 s
    th = (bad[(bad >> 12) == 0x8] & 0xFFF).astype(np.int64)
    assert np.count_nonzero(np.diff(th) < -10) > 200
    with pytest.raises(ValueError, match="no TIME_HIGH"):
        corrupt_time_high(words, np.random.default_rng(0), int(np.flatnonzero((words >> 12) != 0x8)[0]), 1)
