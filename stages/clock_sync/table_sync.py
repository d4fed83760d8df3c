"""Decoded Parquet tables -> the same tables with `t_ns` (main clock) and `extrapolated` added.

Which device time a table is mapped from (`table_rule`):

| sensor kind | table | device time (clock) | `t_dev_ns` added |
|---|---|---|---|
| event_camera | trigger | `t_us * 1000` (the camera's) | no (`t_us` is it) |
| event_camera | packets | `log_time_ns` (host) | yes |
| flir_camera | meta, frames | mid-exposure `camera_time_ns - exposure_time_us * 500` (the camera's) | yes |
| vectornav_imu | time | `timestartup_ns` (the IMU's) | yes |
| vectornav_imu | imu | `timestartup_ns` of the time row with the same header stamp (the IMU's) | yes |
| ouster_lidar | imu | `t_dev_ns`, after the sync-pulse lock (the LiDAR's) | no |
| ouster_lidar | time_status | `stamp_ns`, the poll's answer (host) | yes |
| gnss | every table | `header_stamp_ns` (host; the reference maps the header stamp) | yes |
| can | every table | `log_time_ns`, the record time (host; the reference's choice) | yes |
| any other | a table with `log_time_ns` | `log_time_ns` (host) | yes |

Frame time convention (FLIR): `t_ns` is **mid-exposure** (camera_time is the end of exposure, the exposure
starts `exposure_time_us` earlier); exposure start on the main clock is `t_ns - exposure_time_us * 500` (to
within the clock skew times the half exposure, < 1 ns).

Rows whose device time is unknown (no metadata joined to a video frame, no TimeGroup row for an IMU message,
LiDAR times before the sync-pulse lock) or lies beyond the extrapolation bound are dropped from the synced
table and counted (`unmapped_rows` in the manifest); the decoded table keeps them. Event quarantine tables
(untrusted sensor time) and CD events (`events_on_main`) are not handled here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline.shards import ShardSet, ShardWriter
from schemas.shards import with_main_time
from schemas.units import NS_PER_US
from stages.clock_sync.main_clock import MainClock

HOST = "host"

DevTimes = Callable[[pa.RecordBatch], tuple[np.ndarray, np.ndarray]]  # batch -> (t_dev_ns int64, valid bool)


@dataclass(frozen=True)
class TableRule:
    """How one decoded table gets its main time: the clock (a sensor or HOST), a description, the device times."""

    clock: str
    source: str
    t_dev: DevTimes
    write_t_dev: bool


def int_column(batch: pa.RecordBatch, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(values int64 with nulls as 0, valid bool) of an integer column (nulls never become float NaN)."""
    col = batch.column(name)
    valid = col.is_valid().to_numpy(zero_copy_only=False)
    values = pc.fill_null(col, 0).to_numpy(zero_copy_only=False).astype(np.int64, copy=False)
    return values, valid


def column_times(name: str, scale: int = 1) -> DevTimes:
    """Device times from one integer column times `scale` (e.g. µs -> ns)."""

    def times(batch: pa.RecordBatch) -> tuple[np.ndarray, np.ndarray]:
        v, ok = int_column(batch, name)
        return v * scale, ok

    return times


def flir_mid_exposure(batch: pa.RecordBatch) -> tuple[np.ndarray, np.ndarray]:
    """Mid-exposure camera-clock ns: camera_time (end of exposure) minus half the exposure."""
    cam, ok_c = int_column(batch, "camera_time_ns")
    expo, ok_e = int_column(batch, "exposure_time_us")
    return cam - expo * (NS_PER_US // 2), ok_c & ok_e


def joined_times(key: str, keys: np.ndarray, values: np.ndarray) -> DevTimes:
    """Device times looked up by an equal key column (e.g. IMU rows -> TimeGroup rows by header stamp)."""
    order = np.argsort(keys, kind="stable")
    k, v = np.asarray(keys, dtype=np.int64)[order], np.asarray(values, dtype=np.int64)[order]

    def times(batch: pa.RecordBatch) -> tuple[np.ndarray, np.ndarray]:
        q, ok = int_column(batch, key)
        if k.size == 0:
            return np.zeros(q.size, np.int64), np.zeros(q.size, bool)
        j = np.clip(np.searchsorted(k, q), 0, k.size - 1)
        found = ok & (k[j] == q)
        return np.where(found, v[j], 0), found

    return times


def table_rule(sensor: str, kind: str, table: str, names: list[str]) -> TableRule | None:
    """The rule of table `<sensor>/<table>` of a sensor of `kind` (None: not mapped here); see the module doc.

    The VectorNav `imu` table and the Ouster `imu` table need data from elsewhere and get their rules from
    the stage (`joined_times`, the lock mask).
    """
    if kind == "event_camera":
        if table == "trigger":
            return TableRule(sensor, "t_us * 1000", column_times("t_us", NS_PER_US), False)
        if table == "packets":
            return TableRule(HOST, "log_time_ns", column_times("log_time_ns"), True)
        return None
    if kind == "flir_camera" and table in ("meta", "frames"):
        return TableRule(sensor, "camera_time_ns - exposure_time_us * 500 (mid-exposure)", flir_mid_exposure, True)
    if kind == "vectornav_imu" and table == "time":
        return TableRule(sensor, "timestartup_ns", column_times("timestartup_ns"), True)
    if kind == "ouster_lidar" and table == "time_status":
        return TableRule(HOST, "stamp_ns", column_times("stamp_ns"), True)
    if kind == "gnss" and "header_stamp_ns" in names:
        return TableRule(HOST, "header_stamp_ns", column_times("header_stamp_ns"), True)
    if kind in ("vectornav_imu", "ouster_lidar", "event_camera"):
        return None
    if "log_time_ns" in names:
        return TableRule(HOST, "log_time_ns", column_times("log_time_ns"), True)
    return None


def table_schema(src: ShardSet, stream: str) -> pa.Schema:
    """Arrow schema of a decoded table (from its first part; every table has at least one)."""
    return pq.read_schema(src.parquet_files(stream)[0])


def sync_table(src: ShardSet, stream: str, out: ShardWriter, rule: TableRule, clock: MainClock,
               batch_rows: int = 1 << 20) -> dict[str, Any]:
    """Write `stream` of `src` with main times into `out` (same stream name); returns its manifest info."""
    schema = table_schema(src, stream)
    out_schema = with_main_time(schema, t_dev=rule.write_t_dev and "t_dev_ns" not in schema.names)
    writer = out.table(stream, out_schema)
    n_in = n_out = n_extrap = 0
    for batch in src.iter_batches(stream, batch_rows=batch_rows):
        t_dev, valid = rule.t_dev(batch)
        m = clock.map(t_dev, valid)
        keep = np.flatnonzero(m.ok)
        n_in += batch.num_rows
        n_out += keep.size
        n_extrap += int(m.extrapolated[keep].sum())
        cols = {name: batch.column(name).take(pa.array(keep)) for name in schema.names}
        if "t_dev_ns" in out_schema.names and "t_dev_ns" not in schema.names:
            cols["t_dev_ns"] = t_dev[keep]
        cols["t_ns"] = m.t_ns[keep]
        cols["extrapolated"] = m.extrapolated[keep]
        writer.append(cols)
    return {"clock": rule.clock, "t_ns_from": rule.source, "rows_in": n_in, "rows": n_out,
            "unmapped_rows": n_in - n_out, "extrapolated_rows": n_extrap}
