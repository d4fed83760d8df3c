"""Teensy coded-PPS firmware model: widths, intervals, coded seconds, 100 Hz phase lock, faults."""

import numpy as np
import pytest

from schemas.rig import PpsProtocol
from schemas.units import NS_PER_MS, NS_PER_S
from stages.simulate.teensy import (
    K_PLAIN,
    K_SPURIOUS,
    LINES,
    check_protocol,
    code_of_second,
    pps_index,
    teensy_edges,
)


def _by_second(edges, s):
    m = edges.second == s
    return edges.rise_ns[m], edges.fall_ns[m], edges.k[m]


def test_coded_seconds_follow_the_8_bit_counter():
    s = np.arange(0, 1100)
    k = code_of_second(s)
    coded = set(s[k >= 0].tolist())
    expected = set(range(0, 6))
    for b in range(1, 5):
        expected |= set(range(256 * b - 1, 256 * b + 6))
    assert coded == expected
    np.testing.assert_array_equal(k[:6], [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(k[255:262], [0, 1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(k[511:518], [0, 1, 2, 3, 4, 5, 6])
    assert k[6] == K_PLAIN and k[254] == K_PLAIN and k[262] == K_PLAIN
    np.testing.assert_array_equal(pps_index([0, 254, 255, 256]), [1, 255, 0, 1])


def test_wide_pulses_encode_the_code_in_their_width():
    e = teensy_edges(0, 600 * NS_PER_S)
    for line in ("EVENT", "LIDAR"):
        ed = e[line]
        assert ed.rise_ns.size == 600
        np.testing.assert_array_equal(ed.rise_ns, np.arange(600) * NS_PER_S)
        w = ed.width_ns // NS_PER_MS
        np.testing.assert_array_equal(w[:7], [30, 40, 50, 60, 70, 80, 10])
        np.testing.assert_array_equal(w[254:263], [10, 20, 30, 40, 50, 60, 70, 80, 10])
        np.testing.assert_array_equal(ed.width_ns[ed.k == K_PLAIN], 10 * NS_PER_MS)
        np.testing.assert_array_equal(
            ed.width_ns[ed.k >= 0], (20 + 10 * ed.k[ed.k >= 0].astype(np.int64)) * NS_PER_MS
        )


def test_split_pulses_encode_the_code_in_the_rise_interval():
    e = teensy_edges(0, 600 * NS_PER_S)
    for line in ("IMU", "RGB_1HZ"):
        ed = e[line]
        np.testing.assert_array_equal(ed.width_ns, 10 * NS_PER_MS)
        for s in list(range(0, 8)) + list(range(254, 263)):
            rise, _, k = _by_second(ed, s)
            code = int(code_of_second(s))
            if code < 0:
                np.testing.assert_array_equal(rise, [s * NS_PER_S])
            else:
                np.testing.assert_array_equal(
                    rise, [s * NS_PER_S, s * NS_PER_S + (30 + 10 * code) * NS_PER_MS]
                )
                np.testing.assert_array_equal(k, [code, code])
        assert np.all(np.diff(ed.rise_ns) > 0)


def test_rgb_l_is_100hz_and_phase_locked_to_every_pps():
    e = teensy_edges(0, 20 * NS_PER_S, missed_seconds=[7])
    trig = e["RGB_L"]
    assert trig.rise_ns.size == 2000
    np.testing.assert_array_equal(trig.rise_ns, np.arange(2000) * 10 * NS_PER_MS)
    np.testing.assert_array_equal(trig.width_ns, 5 * NS_PER_MS)
    pps = e["EVENT"].rise_ns
    assert np.isin(pps, trig.rise_ns).all()
    # the free-running timer keeps triggering through a missed PPS
    assert ((trig.rise_ns >= 7 * NS_PER_S) & (trig.rise_ns < 8 * NS_PER_S)).sum() == 100


def test_negative_start_and_window_cut():
    e = teensy_edges(-3 * NS_PER_S, 5 * NS_PER_S + 20 * NS_PER_MS)
    for line in LINES:
        assert e[line].rise_ns.min() == 0
        assert e[line].rise_ns.max() < 5 * NS_PER_S + 20 * NS_PER_MS
    # a window starting between a coded split pulse's two edges keeps the second edge
    e2 = teensy_edges(2 * NS_PER_S + 20 * NS_PER_MS, 3 * NS_PER_S)
    np.testing.assert_array_equal(e2["IMU"].rise_ns, [2 * NS_PER_S + 60 * NS_PER_MS])
    assert e2["IMU"].second[0] == 2 and e2["IMU"].k[0] == 3


def test_missed_seconds_drop_all_pps_lines_but_keep_the_counter():
    e = teensy_edges(0, 300 * NS_PER_S, missed_seconds=[3, 100, 257])
    for line in ("EVENT", "LIDAR", "IMU", "RGB_1HZ"):
        ed = e[line]
        assert not np.isin(ed.second, [3, 100, 257]).any()
        _, _, k = _by_second(ed, 258)
        assert k[0] == 3  # later codes still follow ppsIndex = (s + 1) mod 256
    assert e["EVENT"].rise_ns.size == 297


def test_spurious_pulses_are_added_and_validated():
    sp = {"EVENT": np.array([10_500 * NS_PER_MS]), "IMU": np.array([11_300 * NS_PER_MS, 12_700 * NS_PER_MS])}
    e = teensy_edges(0, 20 * NS_PER_S, spurious_edges_ns=sp, spurious_width_ns=2 * NS_PER_MS)
    ev = e["EVENT"]
    m = ev.k == K_SPURIOUS
    np.testing.assert_array_equal(ev.rise_ns[m], sp["EVENT"])
    np.testing.assert_array_equal(ev.width_ns[m], 2 * NS_PER_MS)
    assert ev.second[m][0] == 10 and ev.rise_ns.size == 21
    assert (e["IMU"].k == K_SPURIOUS).sum() == 2
    assert np.all(np.diff(e["IMU"].rise_ns) > 0)
    with pytest.raises(ValueError, match="overlaps"):
        teensy_edges(0, 5 * NS_PER_S, spurious_edges_ns={"EVENT": np.array([1_005 * NS_PER_MS])})
    with pytest.raises(ValueError, match="unknown lines"):
        teensy_edges(0, 5 * NS_PER_S, spurious_edges_ns={"GPS": np.array([500 * NS_PER_MS])})
    with pytest.raises(ValueError, match="greater"):
        teensy_edges(5, 5)


def test_the_protocol_drives_the_firmware_model():
    proto = PpsProtocol(block_s=128, max_code=4, wide_base_ms=30, wide_step_ms=20, split_rise_base_ms=40,
                        split_rise_step_ms=20, trigger_hz=50, trigger_high_ms=10)
    np.testing.assert_array_equal(pps_index([0, 126, 127, 128], proto), [1, 127, 0, 1])
    k = code_of_second(np.arange(140), proto)
    assert set(np.flatnonzero(k >= 0).tolist()) == {0, 1, 2, 3, 127, 128, 129, 130, 131}
    e = teensy_edges(0, 140 * NS_PER_S, protocol=proto)
    wide = e["EVENT"]
    for kk in range(5):
        w = wide.width_ns[wide.k == kk]
        assert w.size and np.all(w == (30 + 20 * kk) * NS_PER_MS)
    assert np.all(wide.width_ns[wide.k == K_PLAIN] == 10 * NS_PER_MS)
    split = e["IMU"]
    for kk in range(5):
        rise = split.rise_ns[split.k == kk]
        sec = split.second[split.k == kk]
        assert set((rise - sec * NS_PER_S).tolist()) == {0, (40 + 20 * kk) * NS_PER_MS}
    trig = e["RGB_L"]
    assert np.all(np.diff(trig.rise_ns) == 20 * NS_PER_MS) and np.all(trig.width_ns == 10 * NS_PER_MS)


@pytest.mark.parametrize("bad", [{"wide_step_ms": 7}, {"trigger_hz": 300}, {"split_rise_base_ms": 10},
                                 {"max_code": 255}, {"wide_base_ms": 900, "wide_step_ms": 20}])
def test_a_protocol_the_firmware_cannot_emit_is_refused(bad):
    with pytest.raises(ValueError, match="pps"):
        check_protocol(PpsProtocol(**bad))
