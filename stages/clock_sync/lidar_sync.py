"""Ouster LiDAR on the main clock: per-column times of every scan, the scan index, the Ouster IMU table.

Clock model (`pulses.ouster_pulses`): after the first sync pulse the Ouster timestamp is set to a whole second at
every pulse, so ``t_main = t_dev - c * 1e9`` (c from the TimeStatus polls) to within the oscillator's skew
times the time since the last pulse (<= 100 µs at 100 ppm; RMS about skew / sqrt(3) * 1 s). The stage fits
the implied pulses (t_dev = (s + c) s, t = s) with the Kalman filter, which reproduces that map exactly and
gives the same bounded extrapolation as every other sensor.

Lock. Before the first pulse the timestamps are the free-running oscillator's, which the model cannot map
(they are off by up to 0.5 s). At the lock the timestamp snaps to the whole second ``T_L = (s_0 + c) s``:
forward when the oscillator was behind it, backward when ahead. So in stream order, a time is post-lock iff it
is >= T_L and it comes after the last backward jump (> `lock_jump_ns`, params `lidar_lock_jump_ns`) that lands
in ``[T_L, T_L + 1 s)``. A snap smaller than that is not seen; it costs at most that much error on the few columns
before it.

Output under `<lidar>/`: `scans/scan_<NNNNNN>.npz` (same names as the decoded scans) with `t_ns` (W,) int64
main time per column (-1: missing column, before the lock, or beyond the extrapolation bound) and
`extrapolated` (W,) bool; `index/` (LIDAR_SCAN_INDEX_MAIN: the decoded index plus `first_t_ns`, `last_t_ns`);
`imu/` (the Ouster IMU table with `t_ns`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.progress import progress
from pipeline.shards import ShardSet, ShardWriter
from schemas.shards import LIDAR_SCAN_INDEX_MAIN
from schemas.units import NS_PER_S
from stages.clock_sync.config import ClockSyncParams
from stages.clock_sync.main_clock import UNMAPPED_NS, MainClock
from stages.clock_sync.table_sync import TableRule, int_column, sync_table

LOCK_JUMP_NS = ClockSyncParams().lidar_lock_jump_ns  # the default of `lock_jump_ns`
VALID_COLUMN = 1


def lock_start(t_dev_ns: np.ndarray, valid: np.ndarray, lock_dev_ns: int, lock_jump_ns: int = LOCK_JUMP_NS) -> int:
    """Index (into the stream-ordered (N,) arrays) of the first sample that may be post-lock (see module doc)."""
    idx = np.flatnonzero(valid)
    t = np.asarray(t_dev_ns, dtype=np.int64)[idx]
    if t.size < 2:
        return 0
    land = t[1:]
    jump = (np.diff(t) < -lock_jump_ns) & (land >= lock_dev_ns) & (land < lock_dev_ns + NS_PER_S)
    hits = np.flatnonzero(jump)
    return int(idx[hits[-1] + 1]) if hits.size else 0


def locked_mask(t_dev_ns: np.ndarray, valid: np.ndarray, start: int, lock_dev_ns: int) -> np.ndarray:
    """(N,) bool: valid samples at index >= `start` with time >= the lock time."""
    pos = np.arange(np.asarray(t_dev_ns).size)
    return np.asarray(valid, dtype=bool) & (pos >= start) & (np.asarray(t_dev_ns, dtype=np.int64) >= lock_dev_ns)


@dataclass(frozen=True)
class ScanLock:
    """Where the lock falls in the scan stream: scan sequence number and column of the first post-lock column."""

    scan: int
    column: int

    def mask(self, scan: int, t_dev_ns: np.ndarray, valid: np.ndarray, lock_dev_ns: int) -> np.ndarray:
        """(W,) bool post-lock columns of scan `scan`."""
        if scan < self.scan:
            return np.zeros(np.asarray(valid).size, dtype=bool)
        start = self.column if scan == self.scan else 0
        return locked_mask(t_dev_ns, valid, start, lock_dev_ns)


def _scan_columns(src: ShardSet, stream: str, scan: int) -> tuple[np.ndarray, np.ndarray]:
    d = src.npz(f"{stream}/scans", f"scan_{scan:06d}")
    t = d["t_dev_ns"].astype(np.int64)
    return t, ((d["status"] & VALID_COLUMN) != 0) & (t > 0)


def find_scan_lock(src: ShardSet, stream: str, index: dict[str, np.ndarray], lock_dev_ns: int,
                   lock_jump_ns: int = LOCK_JUMP_NS) -> ScanLock:
    """The lock position among the scans that may hold columns in ``[T_L, T_L + 1 s)`` (found by the index)."""
    first, last, seq = index["first_t_dev_ns"], index["last_t_dev_ns"], index["scan"]
    cand = np.flatnonzero((first >= 0) & (first < lock_dev_ns + NS_PER_S) & (last >= lock_dev_ns - NS_PER_S))
    if cand.size == 0:
        return ScanLock(0, 0)
    times, valids, owner = [], [], []
    for i in range(int(cand[0]), int(cand[-1]) + 1):
        t, v = _scan_columns(src, stream, int(seq[i]))
        times.append(t)
        valids.append(v)
        owner.append(np.stack([np.full(t.size, seq[i]), np.arange(t.size)], axis=1))
    k = lock_start(np.concatenate(times), np.concatenate(valids), lock_dev_ns, lock_jump_ns)
    if k == 0:  # no snap back: the threshold T_L alone separates the pre-lock columns
        return ScanLock(0, 0)
    pos = np.concatenate(owner)[k]
    return ScanLock(int(pos[0]), int(pos[1]))


def sync_scans(src: ShardSet, stream: str, out: ShardWriter, clock: MainClock, lock_dev_ns: int,
               lock_jump_ns: int = LOCK_JUMP_NS) -> dict[str, Any]:
    """Per-column main times of every scan and the index with first/last t_ns; returns the manifest info."""
    table = src.read_table(f"{stream}/index")
    index = {name: table.column(name).to_numpy() for name in ("scan", "first_t_dev_ns", "last_t_dev_ns")}
    lock = find_scan_lock(src, stream, index, lock_dev_ns, lock_jump_ns)
    first_t = np.full(table.num_rows, UNMAPPED_NS, dtype=np.int64)
    last_t = np.full(table.num_rows, UNMAPPED_NS, dtype=np.int64)
    n_valid = n_mapped = n_extrap = n_prelock = 0
    scans = index["scan"].tolist()
    for row, scan in progress(enumerate(scans), total=len(scans), desc=f"clock_sync {stream} scans", unit="scan"):
        t_dev, valid = _scan_columns(src, stream, scan)
        locked = lock.mask(scan, t_dev, valid, lock_dev_ns)
        m = clock.map(t_dev, locked)
        out.write_npz(f"{stream}/scans", f"scan_{scan:06d}", t_ns=m.t_ns, extrapolated=m.extrapolated & m.ok)
        ok = np.flatnonzero(m.ok)
        if ok.size:
            first_t[row], last_t[row] = m.t_ns[ok[0]], m.t_ns[ok[-1]]
        n_valid += int(valid.sum())
        n_prelock += int((valid & ~locked).sum())
        n_mapped += ok.size
        n_extrap += int(m.extrapolated[ok].sum())
    out.table(f"{stream}/index", LIDAR_SCAN_INDEX_MAIN).append(
        table.append_column("first_t_ns", pa.array(first_t)).append_column("last_t_ns", pa.array(last_t))
    )
    return {"clock": clock.name, "t_ns_from": "column t_dev_ns (pulse-locked model)", "scans": table.num_rows,
            "valid_columns": n_valid, "mapped_columns": n_mapped, "prelock_columns": n_prelock,
            "unmapped_columns": n_valid - n_mapped, "extrapolated_columns": n_extrap,
            "lock": {"t_dev_ns": lock_dev_ns, "scan": lock.scan, "column": lock.column}}


def imu_rule(src: ShardSet, stream: str, sensor: str, lock_dev_ns: int, lock_jump_ns: int = LOCK_JUMP_NS) -> TableRule:
    """Rule of the Ouster IMU table: its `t_dev_ns`, post-lock rows only (lock found over the whole table)."""
    t = src.read_table(stream, ["t_dev_ns"]).column("t_dev_ns").to_numpy().astype(np.int64)
    start = lock_start(t, t > 0, lock_dev_ns, lock_jump_ns)
    offset = [0]

    def times(batch: pa.RecordBatch) -> tuple[np.ndarray, np.ndarray]:
        v, ok = int_column(batch, "t_dev_ns")
        pos = offset[0] + np.arange(v.size)
        offset[0] += v.size
        return v, ok & (v > 0) & (pos >= start) & (v >= lock_dev_ns)

    return TableRule(sensor, "t_dev_ns (pulse-locked model)", times, False)


def sync_imu(src: ShardSet, stream: str, out: ShardWriter, sensor: str, clock: MainClock, lock_dev_ns: int,
             lock_jump_ns: int = LOCK_JUMP_NS, batch_rows: int = 1 << 20) -> dict[str, Any]:
    """The Ouster IMU table with main times (post-lock rows)."""
    return sync_table(src, stream, out, imu_rule(src, stream, sensor, lock_dev_ns, lock_jump_ns), clock, batch_rows)
