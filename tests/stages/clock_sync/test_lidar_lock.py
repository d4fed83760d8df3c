"""Ouster lock detection in stream order, and the pre-lock map: the jump at the lock measured from the column grid
across it, free-running column times taken through the lock onto the main clock."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.units import NS_PER_S
from stages.clock_sync.lidar_sync import (
    LOCK_JUMP_NS,
    PreLockMap,
    column_period_ns,
    grid_jump,
    lock_start,
    locked_mask,
    scan_sequence,
)

COLUMN_NS = 97_656


def _stream(snap_ns: int, n_pre: int = 20_000, n_post: int = 20_000):
    """Column times: free-running oscillator, then locked at T_L = 120 s; the oscillator was `snap_ns` ahead."""
    lock = 120 * NS_PER_S
    pre = lock + snap_ns - np.arange(n_pre, 0, -1, dtype=np.int64) * COLUMN_NS
    post = lock + 10_000 + np.arange(n_post, dtype=np.int64) * COLUMN_NS
    return np.concatenate([pre, post]), lock, n_pre


@pytest.mark.parametrize("snap_ns", [300_000_000, -300_000_000, 2 * LOCK_JUMP_NS, -2 * LOCK_JUMP_NS])
def test_pre_lock_columns_are_masked(snap_ns):
    t, lock, n_pre = _stream(snap_ns)
    valid = np.ones(t.size, bool)
    valid[::97] = False  # missing columns do not matter
    start = lock_start(t, valid, lock)
    mask = locked_mask(t, valid, start, lock)
    np.testing.assert_array_equal(mask[:n_pre], np.zeros(n_pre, bool))
    np.testing.assert_array_equal(mask[n_pre:], valid[n_pre:])


def test_no_lock_inside_the_stream_keeps_everything_after_the_lock_time():
    lock = 50 * NS_PER_S
    t = lock + 5 * NS_PER_S + np.arange(10_000, dtype=np.int64) * COLUMN_NS
    t[5000:] -= 40_000  # a normal snap at a later pulse (skew * 1 s): not a lock
    valid = np.ones(t.size, bool)
    assert lock_start(t, valid, lock) == 0
    assert locked_mask(t, valid, 0, lock).all()


@pytest.mark.parametrize("snap_ns", [-142_769_726, 300_000_123, 20_000, -2 * LOCK_JUMP_NS])
def test_grid_across_the_lock_measures_the_jump(snap_ns):
    """Free-running columns, then the same oscillator re-labelled at the lock: the jump comes back from the grid
    to well under a ns, with columns missing and 20 ns timestamp jitter."""
    rng = np.random.default_rng(4)
    period = 97_656.25 * (1 - 30e-6)  # the oscillator's column period (a 30 ppm slow oscillator)
    lock_dev = 121 * NS_PER_S
    n = np.arange(-10_240, 10_000, dtype=np.int64)  # 1 s before, ~1 s after the lock (column 0 = first locked)
    free = lock_dev - snap_ns + np.rint(n * period + 40_000 + rng.normal(0, 20, n.size)).astype(np.int64)
    post = n >= 0
    t_dev = np.where(post, free + snap_ns, free)
    keep = rng.random(n.size) > 0.05
    pre_sel, post_sel = keep & ~post, keep & post
    delta, b, rms, std = grid_jump(n[pre_sel], t_dev[pre_sel], n[post_sel], t_dev[post_sel], 0, lock_dev)
    assert b == pytest.approx(period, abs=1e-3)
    assert rms == pytest.approx(20, rel=0.1)
    assert abs(delta - snap_ns) < max(5 * std, 1.0) and std < 1.0


def testscan_sequence_unwraps_the_frame_id_and_keeps_gaps():
    seq = scan_sequence(np.array([65_533, 65_534, 65_535, 0, 2, 3]))
    np.testing.assert_array_equal(seq, [0, 1, 2, 3, 5, 6])


def test_column_period_from_the_lidar_mode():
    assert column_period_ns({"config_params": {"lidar_mode": "1024x10"}}) == pytest.approx(1e9 / 10_240)
    assert column_period_ns({"config_params": {"lidar_mode": "2048x10"}}) == pytest.approx(1e9 / 20_480)
    assert column_period_ns({"lidar_data_format": {"columns_per_frame": 512, "fps": 20}}) == pytest.approx(1e9 / 10_240)
    with pytest.raises(ValueError, match="lidar mode"):
        column_period_ns({})


def test_pre_lock_map_goes_through_the_lock_with_the_oscillator_rate():
    """A column 2 s of oscillator time before the lock lands 2 s * (main per oscillator ns) before the lock."""
    m = PreLockMap(lock_dev_ns=121 * NS_PER_S, lock_t_ns=0, delta_ns=-1e8, column_period_ns=97_653.32,
                   main_period_ns=97_656.25, delta_std_ns=0.1, lock_std_ns=10_000.0, rate_std=1e-6,
                   grid_rms_ns=0.5, grid_columns=(10_000, 10_000), rate_seconds=11.0)
    free = np.array([121 * NS_PER_S + 100_000_000 - 2 * NS_PER_S])  # 2 s before the lock, free-running
    t = m.to_main(free)
    assert t[0] == pytest.approx(-2e9 * 97_656.25 / 97_653.32, abs=1)
    assert m.error_std_ns(free)[0] == pytest.approx(np.hypot(10_000.0, 2_000.0), rel=1e-3)
    assert m.info()["oscillator_rate_ppm"] == pytest.approx(-30.0, abs=0.1)
