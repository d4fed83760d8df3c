"""Read API of the clock_sync output: the one module downstream stages (odometry, events, ground truth) and
tests outside clock_sync import from `stages.clock_sync`.

Times are int64 ns: `t_ns` on the main clock (0 = the first coded PPS), `t_dev_ns` on a sensor's own clock.
Every function takes the synced directory (`str | Path`) or an already opened `ShardSet`; an incomplete output
(no `_manifest.json`) or another stage's is a `ShardError`, and so is a sensor that was not synced (its
`clock_report.json` entry says why).

- `open_synced(synced)`: the output, validated;
- `synced_tables(synced)`, `read_synced_table(synced, stream)`, `iter_synced_batches(synced, stream)`: every
  decoded table of a synced sensor with `t_ns` (int64 main ns) and `extrapolated` (bool) added (`<sensor>/imu`,
  `<cam>/frames`, `gps/fix`, ...; see `stages.clock_sync.table_sync` for which device time each is mapped from);
- `iter_events_on_main(decoded, synced, sensor)`: an event camera's CD events on the main clock;
- `lidar_scan_index`, `lidar_column_times`, `iter_lidar_column_times`: the Ouster's per-column main times, scans
  recorded before the sync-pulse lock included (flagged `pre_lock`, per column and per scan);
- `clock(synced, sensor)`, `to_main(synced, sensor, t_dev_ns)`, `clock_fit(synced, sensor)`: the clock maps;
- `synced_clocks(synced)`, `clock_report(synced)`: which clocks were fitted, and the per-sensor QA report.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.shards import ShardSet, open_shards
from stages.clock_sync import events_on_main
from stages.clock_sync.clock_store import CLOCK_STREAM, load_clock, main_clock
from stages.clock_sync.kalman import ClockFit
from stages.clock_sync.layout import QA_STREAM, REPORT_FILE, STAGE_NAME
from stages.clock_sync.main_clock import MainClock, Mapped

__all__ = ["ClockFit", "LidarColumnTimes", "MainClock", "Mapped", "clock", "clock_fit", "clock_report",
           "iter_events_on_main", "iter_lidar_column_times", "iter_synced_batches", "lidar_column_times",
           "lidar_scan_index", "open_synced", "read_synced_table", "synced_clocks", "synced_tables", "to_main"]

Synced = str | Path | ShardSet
DEFAULT_BATCH_ROWS = events_on_main.DEFAULT_BATCH_ROWS


def open_synced(synced: Synced) -> ShardSet:
    """The clock_sync output at `synced` (ShardError when incomplete or written by another stage)."""
    return synced if isinstance(synced, ShardSet) else open_shards(synced, stage=STAGE_NAME)


def synced_tables(synced: Synced) -> list[str]:
    """Names of the synced tables (`<sensor>/<table>`, each with `t_ns` and `extrapolated`), sorted."""
    syn = open_synced(synced)
    return sorted(s for s, r in syn.streams.items()
                  if r["kind"] == "parquet" and not s.startswith((f"{CLOCK_STREAM}/", f"{QA_STREAM}/")))


def read_synced_table(synced: Synced, stream: str, columns: list[str] | None = None) -> pa.Table:
    """A whole synced table: the decoded columns plus `t_ns` (int64 main ns) and `extrapolated` (bool); rows
    that could not be mapped are left out (counted in the manifest's `unmapped_rows`)."""
    return open_synced(synced).read_table(stream, columns)


def iter_synced_batches(synced: Synced, stream: str, columns: list[str] | None = None,
                        batch_rows: int = DEFAULT_BATCH_ROWS) -> Iterator[pa.RecordBatch]:
    """A synced table in record batches of at most `batch_rows` rows (bounded memory), in stream order."""
    yield from open_synced(synced).iter_batches(stream, columns, batch_rows)


def iter_events_on_main(decoded: Synced, synced: Synced, sensor: str,
                        batch_rows: int = DEFAULT_BATCH_ROWS) -> Iterator[pa.RecordBatch]:
    """CD events of event camera `sensor` on the main clock, in stream order, bounded memory.

    decoded: the decode output (the events themselves); synced: the clock_sync output (the camera's clock, or
    its rewritten events). Batches (`schemas.shards.EVENTS_CD_MAIN`): `t_us` int64 sensor µs, `x`, `y` uint16
    px, `p` uint8 (1 = ON), `t_ns` int64 main ns, `extrapolated` bool. Events beyond the clock's extrapolation
    bound are left out (the manifest's `qa.events` counts them).
    """
    dec = decoded if isinstance(decoded, ShardSet) else open_shards(decoded, stage="decode")
    yield from events_on_main.iter_events_on_main(dec, open_synced(synced), sensor, batch_rows)


@dataclass(frozen=True)
class LidarColumnTimes:
    """Main times of one LiDAR scan's columns: t_ns (W,) int64 main ns; mapped (W,) bool: the column has a main
    time (False, t_ns -1, for a column that was missing or beyond the extrapolation bound, or recorded before the
    sync-pulse lock when the pre-lock map failed or was disabled: the manifest's `<lidar>/scans` info
    `pre_lock.error` says why). Pre-lock columns have negative main times (before main second 0): use `mapped`,
    never the sign of t_ns, to tell mapped columns; extrapolated (W,) bool;
    pre_lock (W,) bool: the column was recorded before the Ouster locked to its sync pulse and its time comes from
    the free-running clock through the column grid across the lock (`stages.clock_sync.lidar_sync`: estimated
    error in `clock_report(...)["sensors"][<lidar>]["pre_lock"]`, a few µs to tens of µs; pre-lock columns are
    also `extrapolated`, they lie before the first pulse)."""

    scan: int
    t_ns: np.ndarray
    extrapolated: np.ndarray
    pre_lock: np.ndarray
    mapped: np.ndarray


def lidar_scan_index(synced: Synced, sensor: str) -> pa.Table:
    """The LiDAR's scan index on the main clock (`lidar_sync.LIDAR_SCAN_INDEX_SYNCED`): one row per scan with
    `scan` (sequence number, the key of `lidar_column_times`), `frame_id`, the decoded device-time columns,
    `first_t_ns` / `last_t_ns` (int64 main ns of the first / last mapped column), `pre_lock` (bool:
    the scan has columns mapped from the free-running, pre-lock clock), `n_pre_lock_columns` and
    `n_mapped_columns` (0: none mapped; first/last_t_ns are then -1, otherwise they may be negative: pre-lock
    scans lie before main second 0)."""
    return open_synced(synced).read_table(f"{sensor}/index")


def lidar_column_times(synced: Synced, sensor: str, scan: int) -> LidarColumnTimes:
    """Per-column main times of scan `scan` (a `scan` value of `lidar_scan_index`); columns are in measurement
    order, as the decoded scan's arrays."""
    d = open_synced(synced).npz(f"{sensor}/scans", f"scan_{int(scan):06d}")
    pre = d["pre_lock"] if "pre_lock" in d else np.zeros(d["t_ns"].shape, dtype=bool)
    mapped = d["mapped"] if "mapped" in d else d["t_ns"] >= 0  # outputs written before pre-lock columns were mapped
    return LidarColumnTimes(int(scan), d["t_ns"], d["extrapolated"], pre, mapped)


def iter_lidar_column_times(synced: Synced, sensor: str) -> Iterator[LidarColumnTimes]:
    """`lidar_column_times` of every scan, in index order (one scan in memory at a time)."""
    syn = open_synced(synced)
    for scan in lidar_scan_index(syn, sensor).column("scan").to_numpy().tolist():
        yield lidar_column_times(syn, sensor, scan)


def synced_clocks(synced: Synced) -> list[str]:
    """The fitted clocks: sensor names with a clock (and `host`, the bag record clock, when fitted)."""
    prefix = f"{CLOCK_STREAM}/"
    return sorted(s[len(prefix):] for s in open_synced(synced).streams if s.startswith(prefix))


def clock(synced: Synced, sensor: str) -> MainClock:
    """The clock map of `sensor` (or `host`): `MainClock.map(t_dev_ns)` -> `Mapped` (t_ns int64, extrapolated,
    ok), the same function the stage mapped every stream of the sensor with, with the stage's bound."""
    return main_clock(open_synced(synced), sensor)


def to_main(synced: Synced, sensor: str, t_dev_ns: np.ndarray, valid: np.ndarray | None = None) -> Mapped:
    """Device times (N,) int64 ns of `sensor` -> `Mapped`: t_ns (N,) int64 main ns (-1 where not ok),
    extrapolated (N,) bool, ok (N,) bool (False beyond the extrapolation bound or where `valid` is False)."""
    return clock(synced, sensor).map(np.asarray(t_dev_ns, dtype=np.int64), valid)


def clock_fit(synced: Synced, sensor: str) -> ClockFit:
    """The smoothed Kalman fit of `sensor` at its pulses (offset, skew, variances, innovations, gate flags)."""
    return load_clock(open_synced(synced), sensor)


def clock_report(synced: Synced) -> dict[str, Any]:
    """`clock_report.json`: per sensor status, pulses used / rejected by reason, missed seconds, drift (ppm),
    residual and innovation RMS (ns), the Kalman noise used, and with truth the clock's accuracy (µs)."""
    syn = open_synced(synced)
    return dict(json.loads((syn.directory / REPORT_FILE).read_text()))
