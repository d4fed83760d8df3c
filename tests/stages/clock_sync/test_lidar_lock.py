"""Ouster lock detection in stream order: free-running times before the first sync pulse are never mapped."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.units import NS_PER_S
from stages.clock_sync.lidar_sync import LOCK_JUMP_NS, lock_start, locked_mask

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
