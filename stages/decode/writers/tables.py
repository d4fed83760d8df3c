"""Flat Parquet tables of the simple message types: one row per message, every field later stages need.

| kind | message type | table columns (`schemas.shards`) | gaps from |
|---|---|---|---|
| imu | sensor_msgs/msg/Imu | IMU | header stamp |
| timegroup | vectornav_msgs/msg/TimeGroup | TIMEGROUP | timestartup (VectorNav clock) |
| navsatfix | sensor_msgs/msg/NavSatFix | NAVSATFIX | header stamp |
| odometry | nav_msgs/msg/Odometry | ODOMETRY | header stamp |
| ouster_time_status | ouster_http_node/msg/TimeStatus | OUSTER_TIME_STATUS | none (polled, no fixed period) |
| image_meta | flir_camera_msgs/msg/ImageMetaData | IMAGE_META | header stamp |

Rows are in sensor order (the dispatcher restores it from the bag's record order, see `stages.decode.reorder`), keyed by
the gap column. Unsigned 64-bit fields (device times, counters) are stored as int64: ns or counts below 2^63.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pyarrow as pa

from pipeline.shards import ShardWriter
from schemas.shards import IMAGE_META, IMU, NAVSATFIX, ODOMETRY, OUSTER_TIME_STATUS, TIMEGROUP
from stages.decode.params import DecodeParams
from stages.decode.writers.column_buffers import RowBuffer
from stages.decode.writers.protocol import StreamReport, stamp_ns
from stages.decode.writers.topic_stats import TopicLog

Row = tuple[Any, ...]


def _imu(msg: Any, log_ns: int) -> Row:
    w, a, q = msg.angular_velocity, msg.linear_acceleration, msg.orientation
    return (stamp_ns(msg.header.stamp), log_ns, w.x, w.y, w.z, a.x, a.y, a.z, q.x, q.y, q.z, q.w,
            bool(msg.orientation_covariance[0] != -1.0), msg.orientation_covariance, msg.angular_velocity_covariance,
            msg.linear_acceleration_covariance)


def _timegroup(msg: Any, log_ns: int) -> Row:
    return (stamp_ns(msg.header.stamp), log_ns, msg.group_fields, msg.timestartup, msg.timegps, msg.gpstow,
            msg.gpsweek, msg.timesyncin, msg.timegpspps, msg.syncincnt, msg.syncoutcnt)


def _navsatfix(msg: Any, log_ns: int) -> Row:
    return (stamp_ns(msg.header.stamp), log_ns, msg.latitude, msg.longitude, msg.altitude, msg.position_covariance,
            msg.position_covariance_type, msg.status.status, msg.status.service)


def _odometry(msg: Any, log_ns: int) -> Row:
    pose, twist = msg.pose.pose, msg.twist.twist
    p, q, v, w = pose.position, pose.orientation, twist.linear, twist.angular
    return (stamp_ns(msg.header.stamp), log_ns, msg.header.frame_id, msg.child_frame_id, p.x, p.y, p.z,
            q.x, q.y, q.z, q.w, v.x, v.y, v.z, w.x, w.y, w.z, msg.pose.covariance, msg.twist.covariance)


def _time_status(msg: Any, log_ns: int) -> Row:
    return (log_ns, stamp_ns(msg.stamp), msg.timestamp_time, msg.sync_pulse_locked, msg.diagnostics_count,
            msg.diagnostics_count_unfiltered, msg.time_options_sync_pulse_in)


def _image_meta(msg: Any, log_ns: int) -> Row:
    return (stamp_ns(msg.header.stamp), log_ns, msg.camera_time, msg.exposure_time, msg.max_exposure_time,
            msg.gain, msg.brightness, msg.line_status)


def _header_key(msg: Any) -> int:
    return stamp_ns(msg.header.stamp)


@dataclass(frozen=True)
class TableKind:
    """How one message type becomes a table: schema, row extractor, sensor-order key (= gap column)."""

    schema: pa.Schema
    row: Callable[[Any, int], Row]
    gap_column: str
    key: Callable[[Any], int]
    periodic: bool = True  # count gaps (a polled stream, like the Ouster time status, has no fixed period)


TABLE_KINDS: dict[str, TableKind] = {
    "imu": TableKind(IMU, _imu, "header_stamp_ns", _header_key),
    "timegroup": TableKind(TIMEGROUP, _timegroup, "timestartup_ns", lambda m: int(m.timestartup)),
    "navsatfix": TableKind(NAVSATFIX, _navsatfix, "header_stamp_ns", _header_key),
    "odometry": TableKind(ODOMETRY, _odometry, "header_stamp_ns", _header_key),
    "ouster_time_status": TableKind(OUSTER_TIME_STATUS, _time_status, "stamp_ns", lambda m: stamp_ns(m.stamp),
                                    periodic=False),
    "image_meta": TableKind(IMAGE_META, _image_meta, "header_stamp_ns", _header_key),
}


class TableStream:
    """Writes one topic of a simple type into the table `<stream>/<table>`."""

    def __init__(self, shards: ShardWriter, params: DecodeParams, stream: str, table: str, topic: str, msgtype: str,
                 kind: str) -> None:
        self.stream = stream
        self.kind = TABLE_KINDS[kind]
        self.table = f"{stream}/{table}"
        self.rows = RowBuffer(shards, self.table, self.kind.schema, params)
        self.log = TopicLog(topic, msgtype, self.table, gaps="time" if self.kind.periodic else None, params=params)
        self._gap_at = self.kind.schema.names.index(self.kind.gap_column)

    def order_key(self, topic: str, msg: Any) -> int | None:
        """Sensor-order key of a message (its gap column's value), None when the field is missing."""
        try:
            return self.kind.key(msg)
        except (AttributeError, TypeError):
            return None

    def add(self, topic: str, index: int, log_time_ns: int, msg: Any) -> None:
        """Append one message as a row; a message missing a field is skipped and counted."""
        try:
            row = self.kind.row(msg, log_time_ns)
        except (AttributeError, IndexError, TypeError) as err:
            self.log.seen(log_time_ns)
            self.log.skip("missing_field", index, f"{type(err).__name__}: {err}")
            return
        self.log.seen(log_time_ns, int(row[self._gap_at]))
        self.rows.add(row)

    def skip(self, topic: str, index: int, log_time_ns: int, reason: str, detail: str) -> None:
        """Count a message that never reached `add`."""
        self.log.seen(log_time_ns)
        self.log.skip(reason, index, detail)

    def finish(self) -> StreamReport:
        """Flush the rows; report rows and skipped messages."""
        self.rows.flush()
        counts = {f"{self.table.split('/', 1)[1]}_rows": self.rows.rows}
        if self.log.n_skipped:
            counts["skipped_messages"] = self.log.n_skipped
        return StreamReport(counts, {"topics": {self.log.topic: self.log.info()}})
