"""Coded-PPS decode: codes, anchoring per block, faults, late starts, gaps; never a wrong second."""

import numpy as np
import pytest

from pipeline.errors import ConfigError
from schemas.rig import PpsProtocol
from schemas.units import NS_PER_MS, NS_PER_S
from stages.clock_sync.coded_pps import (
    BAD_CODE,
    CODE_EDGE,
    CODE_MISMATCH,
    CONFLICT,
    DUPLICATE,
    OFF_GRID,
    OK,
    UNANCHORED,
    classify_widths,
    decode_split_coded,
    decode_width_coded,
    pair_split_edges,
)
from stages.clock_sync.config import ClockSyncParams, CodedPpsParams, PulseParams, check_params
from stages.simulate.clocks import ClockParams, DeviceClock
from stages.simulate.teensy import teensy_edges

CLOCK = DeviceClock(
    ClockParams(754_321_987_000, 90.0, 0.01, 5_000.0),
    seed=9,
    t_start_ns=-5 * NS_PER_S,
    t_end_ns=1300 * NS_PER_S,
)


def _wide(t0_s=-3, t1_s=700, **faults):
    e = teensy_edges(t0_s * NS_PER_S, t1_s * NS_PER_S, **faults)["EVENT"]
    rng = np.random.default_rng(0)
    rise = CLOCK.observe_edges(e.rise_ns, rng)
    fall = CLOCK.observe_edges(e.fall_ns, rng)
    return rise, fall - rise, e


def _split(t0_s=-3, t1_s=700, **faults):
    e = teensy_edges(t0_s * NS_PER_S, t1_s * NS_PER_S, **faults)["IMU"]
    return CLOCK.observe_edges(e.rise_ns, np.random.default_rng(1)), e


def _assert_correct(res, truth_second, min_ok):
    ok = res.status == OK
    assert ok.sum() >= min_ok
    np.testing.assert_array_equal(res.second[ok], truth_second[ok])
    assert np.all(res.second[~ok] == -1)


def test_classify_widths_and_pair_split_edges():
    w = np.array([10, 20, 30, 80, 45, 3, 95, -1, 11.5, 21.9]) * NS_PER_MS
    np.testing.assert_array_equal(classify_widths(w.astype(np.int64)), [-1, 0, 1, 6, -2, -2, -2, -1, -1, 0])
    t = np.array([0, 30, 1000, 2000, 2060, 2075, 3000, 3044]) * NS_PER_MS
    code, second_edge = pair_split_edges(t)
    np.testing.assert_array_equal(code, [0, -1, -1, 3, -1, -1, -1, -1])
    np.testing.assert_array_equal(second_edge, [0, 1, 0, 0, 1, 0, 0, 0])


def test_clean_stream_assigns_every_pulse():
    rise, width, e = _wide()
    res = decode_width_coded(rise, width)
    _assert_correct(res, e.second, e.second.size)
    assert res.missed_seconds().size == 0
    _, t_ns = res.accepted()
    np.testing.assert_array_equal(t_ns, e.second * NS_PER_S)
    imu, ei = _split()
    res = decode_split_coded(imu)
    primary = ei.rise_ns == ei.second * NS_PER_S
    _assert_correct(res, np.where(primary, ei.second, -1), primary.sum())
    assert (res.status == CODE_EDGE).sum() == (~primary).sum() == 6 + 7 + 7


def test_missed_pps_spurious_pulses_and_gaps():
    sp = np.array([40_400, 255_500, 256_900, 300_250]) * NS_PER_MS
    rise, width, e = _wide(missed_seconds=[1, 256, 400], spurious_edges_ns={"EVENT": sp})
    # a near-grid spurious pulse of plain width (1.2 ms after second 500's PPS is lost: it replaces it)
    near = np.flatnonzero(e.second == 500)[0]
    rise = np.append(rise, rise[near] + 1_200_000)
    width = np.append(width, 10 * NS_PER_MS)
    truth = np.append(np.where(e.k == -2, -1, e.second), -1)
    # and a 40 s gap in the stream
    keep = (e.second < 600) | (e.second > 640)
    keep = np.append(keep, True)
    rise, width, truth = rise[keep], width[keep], truth[keep]
    res = decode_width_coded(rise, width)
    c = res.counts()
    assert c["bad_code"] == 4  # the 1 ms spurious pulses
    assert c["duplicate"] == 1
    dup = np.flatnonzero(res.status == DUPLICATE)[0]
    assert truth[dup] == -1  # the spurious one lost, the real PPS kept
    np.testing.assert_array_equal(res.missed_seconds(), np.concatenate([[1, 256, 400], np.arange(600, 641)]))
    _assert_correct(res, truth, (truth >= 0).sum())


def test_spurious_split_edges_are_off_grid_and_do_not_break_codes():
    sp = {"IMU": np.array([2_015, 70_400, 255_020, 257_500]) * NS_PER_MS}
    imu, ei = _split(spurious_edges_ns=sp, spurious_width_ns=2 * NS_PER_MS)
    res = decode_split_coded(imu)
    spur = ei.k == -2
    assert np.all(res.status[spur] != OK)
    assert (res.status[spur] == OFF_GRID).sum() == 4
    primary = (ei.rise_ns == ei.second * NS_PER_S) & ~spur
    _assert_correct(res, np.where(primary, ei.second, -1), primary.sum())


def test_sensor_starting_inside_the_first_coded_run_is_anchored():
    rise, width, e = _wide(t0_s=3)
    res = decode_width_coded(rise, width)
    _assert_correct(res, e.second, e.second.size)


def test_sensor_starting_mid_block_needs_coarse_times_and_back_fills():
    rise, width, e = _wide(t0_s=100)
    res = decode_width_coded(rise, width)
    assert (res.status == UNANCHORED).all()
    rng = np.random.default_rng(2)
    approx = e.second * NS_PER_S + rng.normal(0, 20 * NS_PER_S, e.second.size).astype(np.int64)
    res = decode_width_coded(rise, width, approx_t_ns=approx)
    _assert_correct(res, e.second, e.second.size)  # the pulses before s = 255 are back-filled


def test_stream_starting_in_a_later_coded_run_is_not_taken_for_block_0():
    rise, width, e = _wide(t0_s=257, t1_s=900)
    res = decode_width_coded(rise, width, params=CodedPpsParams(assume_first_block=False))
    assert (res.status == UNANCHORED).all()
    approx = e.second * NS_PER_S + 40 * NS_PER_S
    _assert_correct(decode_width_coded(rise, width, approx_t_ns=approx), e.second, e.second.size)


def test_disagreeing_coded_runs_reject_the_span_between_them():
    # Simulate a real missed RTC edge: from second 300 on the counter lags by one, so the codes at block 2
    # (seconds 512..518) claim one second less than the chain's count.
    rise, width, e = _wide(t1_s=800)
    k = e.k.astype(np.int64).copy()
    late = e.second >= 300
    shifted = np.mod(e.second[late], 256)  # ppsIndex lags: index = s mod 256 instead of (s + 1) mod 256
    k[late] = np.where(shifted <= 6, shifted, -1)
    width = np.where(k >= 0, (20 + 10 * k) * NS_PER_MS, 10 * NS_PER_MS) + (width - e.width_ns)
    res = decode_width_coded(rise, width)
    assert (res.status == CONFLICT).sum() > 200
    ok = res.status == OK
    truth_chain = e.second  # dead-reckoned (physical) seconds
    before = ok & (e.second < 300)
    np.testing.assert_array_equal(res.second[before], truth_chain[before])
    after = ok & (e.second >= 300)
    # after the lagging run the decoder follows the codes: one second less, consistently
    np.testing.assert_array_equal(res.second[after], truth_chain[after] - 1)
    assert np.all(res.status[(e.second > 261) & (e.second < 512)] == CONFLICT)


def test_a_wrong_code_is_a_mismatch_not_an_anchor():
    rise, width, e = _wide(t1_s=300)
    i = np.flatnonzero(e.second == 258)[0]
    width[i] = 30 * NS_PER_MS  # claims k = 1 inside the run 255..261
    res = decode_width_coded(rise, width)
    assert res.status[i] == CODE_MISMATCH
    ok = res.status == OK
    np.testing.assert_array_equal(res.second[ok], e.second[ok])
    assert ok.sum() == e.second.size - 1


def test_unsorted_input_keeps_input_order_and_validates_shapes():
    rise, width, e = _wide(t1_s=60)
    perm = np.random.default_rng(3).permutation(rise.size)
    res = decode_width_coded(rise[perm], width[perm])
    np.testing.assert_array_equal(res.second, e.second[perm])
    np.testing.assert_array_equal(res.t_dev_ns, rise[perm])
    with pytest.raises(ValueError, match="width_ns"):
        decode_width_coded(rise, width[:-1])
    with pytest.raises(ValueError, match="approx_t_ns"):
        decode_width_coded(rise, width, approx_t_ns=np.zeros(3, np.int64))


def test_bad_codes_never_assigned():
    rise, width, _ = _wide(t1_s=30)
    width[7] = 55 * NS_PER_MS
    res = decode_width_coded(rise, width)
    assert res.status[7] == BAD_CODE and res.second[7] == -1
    np.testing.assert_array_equal(res.missed_seconds(), [7])


def test_spurious_edges_pairing_into_a_fake_run_are_overruled():
    # spurious edges 30/40/50 ms after the plain PPS of seconds 100..102 read as codes 0, 1, 2 (a fake run)
    fake = np.array([100_030, 101_040, 102_050]) * NS_PER_MS
    imu, ei = _split(spurious_edges_ns={"IMU": fake}, spurious_width_ns=2 * NS_PER_MS)
    res = decode_split_coded(imu)
    fooled = np.isin(ei.rise_ns, [100 * NS_PER_S, 101 * NS_PER_S, 102 * NS_PER_S])
    np.testing.assert_array_equal(res.code[fooled], [0, 1, 2])
    assert np.all(res.status[fooled] == CODE_MISMATCH)
    primary = (ei.rise_ns == ei.second * NS_PER_S) & ~fooled
    _assert_correct(res, np.where(primary, ei.second, -1), primary.sum())


@pytest.mark.parametrize("seed", range(6))
def test_random_heavy_faults_never_give_a_far_wrong_second(seed):
    rng = np.random.default_rng(seed)
    dur = 700
    missed = rng.choice(dur, 30, replace=False)
    e = teensy_edges(-3 * NS_PER_S, dur * NS_PER_S, missed_seconds=missed)["IMU"]
    clock = DeviceClock(
        ClockParams(int(rng.integers(0, 10**13)), float(rng.uniform(-100, 100)), 0.01, 10_000.0),
        seed,
        -4 * NS_PER_S,
        (dur + 1) * NS_PER_S,
    )
    edges = clock.observe_edges(e.rise_ns, rng)
    spurious = clock.to_device(rng.integers(0, dur * NS_PER_S, dur // 2))  # one spurious edge per 2 s
    keep = np.ones(edges.size, bool)
    keep[400:440] = False  # a gap
    t = np.concatenate([edges[keep], spurious])
    res = decode_split_coded(t)
    ok = res.assigned
    true_main = clock.to_main(t[ok])
    # every assigned pulse lies within the grid tolerance of its second (spurious ones only on empty slots)
    assert np.abs(true_main - res.second[ok] * NS_PER_S).max() < 2 * NS_PER_MS
    real = np.concatenate([(e.rise_ns == e.second * NS_PER_S)[keep], np.zeros(spurious.size, bool)])
    assert (ok & real).sum() > 0.95 * real.sum()


def test_a_later_chain_in_a_coded_run_is_not_taken_for_block_0():
    # stream from s = 100 (unanchorable without coarse times), then the device clock jumps by 0.5 s and
    # a new chain starts at s = 513, inside a coded run: it must not be read as block 0.
    rise, width, e = _wide(t0_s=100, t1_s=700)
    jump = e.second >= 513
    rise = np.where(jump, rise + 500 * NS_PER_MS, rise)
    drop = (e.second > 400) & (e.second < 513)
    rise, width, truth = rise[~drop], width[~drop], e.second[~drop]
    res = decode_width_coded(rise, width)
    assert (res.status == UNANCHORED).all()
    approx = truth * NS_PER_S + 7 * NS_PER_S
    _assert_correct(decode_width_coded(rise, width, approx_t_ns=approx), truth, truth.size)


OTHER_PROTOCOL = PpsProtocol(block_s=128, max_code=4, wide_base_ms=30, wide_step_ms=20, split_rise_base_ms=40,
                             split_rise_step_ms=20, trigger_hz=50, trigger_high_ms=10)


def test_the_decoder_follows_the_rig_protocol():
    # the firmware model and the decoder read the same PpsProtocol: another block length and other widths
    e = teensy_edges(-3 * NS_PER_S, 400 * NS_PER_S, missed_seconds=[8, 130], protocol=OTHER_PROTOCOL)
    rng = np.random.default_rng(4)
    rise = CLOCK.observe_edges(e["EVENT"].rise_ns, rng)
    width = CLOCK.observe_edges(e["EVENT"].fall_ns, rng) - rise
    np.testing.assert_array_equal(classify_widths(np.array([10, 30, 110, 20]) * NS_PER_MS, protocol=OTHER_PROTOCOL),
                                  [-1, 0, 4, -2])
    res = decode_width_coded(rise, width, protocol=OTHER_PROTOCOL)
    _assert_correct(res, e["EVENT"].second, e["EVENT"].second.size)
    imu = e["IMU"]
    res = decode_split_coded(CLOCK.observe_edges(imu.rise_ns, rng), protocol=OTHER_PROTOCOL)
    on_pps = imu.rise_ns % NS_PER_S == 0  # the pulses; the others are code edges, 40 + 20 k ms later
    assert (res.status == OK).sum() == on_pps.sum() and (res.status == CODE_EDGE).sum() == (~on_pps).sum()
    _assert_correct(res, imu.second, on_pps.sum())
    # decoded with the firmware's default protocol instead, no pulse gets a (wrong) second
    wrong = decode_width_coded(rise, width)
    assert not np.any((wrong.status == OK) & (wrong.second != e["EVENT"].second))


def test_tolerances_the_protocol_makes_ambiguous_are_config_errors():
    check_params(ClockSyncParams(), PpsProtocol(), "test")
    with pytest.raises(ConfigError, match=r"coded_pps\.width_tol_ns"):
        check_params(ClockSyncParams(coded_pps=CodedPpsParams(width_tol_ns=5 * NS_PER_MS)), PpsProtocol(), "test")
    with pytest.raises(ConfigError, match=r"coded_pps\.interval_tol_ns"):
        check_params(ClockSyncParams(), PpsProtocol(split_rise_step_ms=5, tick_ms=5), "test")
    # the leading-edge threshold (half a second unless set) must separate the widest pulse from the low gap
    check_params(ClockSyncParams(), PpsProtocol(wide_base_ms=60, wide_step_ms=20), "test")
    with pytest.raises(ConfigError, match="max_leading_gap_ns"):
        check_params(ClockSyncParams(pulses=PulseParams(max_leading_gap_ns=100_000_000)),
                     PpsProtocol(wide_base_ms=60, wide_step_ms=20), "test")
    with pytest.raises(ConfigError, match="max_leading_gap_ns"):
        check_params(ClockSyncParams(), PpsProtocol(wide_base_ms=500, wide_step_ms=20), "test")
