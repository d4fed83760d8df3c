"""Shard schemas (pyarrow) and the shard schema version written into every manifest.

Bump SCHEMA_VERSION when a column changes meaning or type; readers refuse versions not in
KNOWN_SCHEMA_VERSIONS. Times are int64 ns (`*_ns`), except EVT3 sensor time, int64 µs (`t_us`).

A field whose metadata names a `PARQUET_ENCODING` is written with that Parquet encoding instead of dictionary
encoding (`pipeline.shards`). The CD event tables (millions of rows per part) use it for every column: the
non-decreasing times and the polarity DELTA_BINARY_PACKED, x and y BYTE_STREAM_SPLIT: a part of 1M events writes
in 47-50 ms, against 72-73 ms with x, y and p dictionary-encoded (94-133 ms with all four), at the same size
(2.46 MB).
"""

from __future__ import annotations

import pyarrow as pa

SCHEMA_VERSION = 2  # 2: standard-message covariances as whole matrices (1 held NavSatFix/Odometry diagonals only)
KNOWN_SCHEMA_VERSIONS = frozenset({2})
PARQUET_ENCODING = b"parquet_encoding"  # field metadata key: the column's Parquet encoding
_DELTA = {PARQUET_ENCODING: b"DELTA_BINARY_PACKED"}
_BYTE_SPLIT = {PARQUET_ENCODING: b"BYTE_STREAM_SPLIT"}

EVENTS_CD = pa.schema(
    [
        pa.field("t_us", pa.int64(), metadata=_DELTA),  # sensor time, µs, rollover-unwrapped, non-decreasing
        pa.field("x", pa.uint16(), metadata=_BYTE_SPLIT),
        pa.field("y", pa.uint16(), metadata=_BYTE_SPLIT),
        pa.field("p", pa.uint8(), metadata=_DELTA),  # 1 = ON (brighter)
    ]
)

EVENTS_TRIGGER = pa.schema(
    [
        ("t_us", pa.int64()),
        ("edge", pa.uint8()),  # EXT_TRIGGER value bit as encoded
        ("id", pa.uint8()),  # trigger channel id
    ]
)

# --- decode stage (`stages.decode`); header stamps and bag record times are host-clock int64 ns ---------------

EVENT_PACKETS = pa.schema(
    [
        ("packet", pa.int64()),  # index of the message on its topic
        ("log_time_ns", pa.int64()),  # bag record time
        ("header_stamp_ns", pa.int64()),
        ("seq", pa.int64()),
        ("n_bytes", pa.int64()),
        ("status", pa.uint8()),  # PACKET_OK / PACKET_MALFORMED / PACKET_UNSUPPORTED
        ("n_cd", pa.int64()),  # clean CD events released by this packet's feed
        ("n_trigger", pa.int64()),
        ("n_quarantined", pa.int64()),  # CD events + triggers held apart
        ("first_t_us", pa.int64()),  # first / last clean CD or trigger time released (-1: none)
        ("last_t_us", pa.int64()),
    ]
)
PACKET_OK, PACKET_MALFORMED, PACKET_UNSUPPORTED = 0, 1, 2

EVENTS_QUARANTINE_CD = pa.schema(
    [
        ("t_us", pa.int64()),  # raw 24-bit word time for span reasons (untrusted); absolute otherwise
        ("x", pa.uint16()),
        ("y", pa.uint16()),
        ("p", pa.uint8()),
        ("reason", pa.uint8()),  # stages.decode.codecs.evt3.REASON_*
        ("span", pa.int64()),  # row of quarantine/spans, -1 for per-event reasons
        ("packet", pa.int64()),
    ]
)

EVENTS_QUARANTINE_TRIGGER = pa.schema(
    [
        ("t_us", pa.int64()),
        ("edge", pa.uint8()),
        ("id", pa.uint8()),
        ("reason", pa.uint8()),
        ("span", pa.int64()),
        ("packet", pa.int64()),
    ]
)

EVENTS_QUARANTINE_SPANS = pa.schema(
    [
        ("span", pa.int64()),
        ("reason", pa.string()),
        ("stream_word_start", pa.int64()),
        ("stream_word_stop", pa.int64()),  # -1: still open at the end of the stream
        ("t_lo_us", pa.int64()),  # last clean time before the span (-1: none)
        ("t_hi_us", pa.int64()),  # last µs of the re-lock tick (-1: never re-locked)
        ("n_events", pa.int64()),
        ("n_triggers", pa.int64()),
        ("first_packet", pa.int64()),
        ("last_packet", pa.int64()),
    ]
)

LIDAR_SCAN_INDEX = pa.schema(
    [
        ("scan", pa.int64()),  # sequence number in the stream (NPZ scans/scan_<scan>.npz)
        ("frame_id", pa.int64()),  # sensor frame id (wraps at 65536)
        ("first_t_dev_ns", pa.int64()),  # first / last valid column time, sensor clock (-1: none)
        ("last_t_dev_ns", pa.int64()),
        ("complete", pa.bool_()),
        ("n_valid_columns", pa.int64()),
        ("n_missing_packets", pa.int64()),
        ("n_packets", pa.int64()),
        ("first_packet_log_time_ns", pa.int64()),  # -1 when unknown
        ("last_packet_log_time_ns", pa.int64()),
    ]
)

OUSTER_IMU = pa.schema(
    [
        ("packet", pa.int64()),
        ("log_time_ns", pa.int64()),
        ("t_dev_ns", pa.int64()),
        ("sys_t_dev_ns", pa.int64()),
        ("accel_t_dev_ns", pa.int64()),
        ("gyro_t_dev_ns", pa.int64()),
    ]
    + [(f"accel_{a}_mps2", pa.float64()) for a in "xyz"]
    + [(f"gyro_{a}_radps", pa.float64()) for a in "xyz"]
)

OUSTER_TIME_STATUS = pa.schema(
    [
        ("log_time_ns", pa.int64()),
        ("stamp_ns", pa.int64()),  # host time of the poll's answer
        ("timestamp_time_ns", pa.int64()),  # sensor clock
        ("sync_pulse_locked", pa.bool_()),
        ("diagnostics_count", pa.int64()),
        ("diagnostics_count_unfiltered", pa.int64()),
        ("time_options_sync_pulse_in", pa.int64()),
    ]
)

IMAGE_META = pa.schema(
    [
        ("header_stamp_ns", pa.int64()),
        ("log_time_ns", pa.int64()),
        ("camera_time_ns", pa.int64()),  # camera clock (end of exposure on the rig)
        ("exposure_time_us", pa.int64()),
        ("max_exposure_time_us", pa.int64()),
        ("gain_db", pa.float32()),
        ("brightness", pa.int16()),
        ("line_status", pa.uint8()),
    ]
)

VIDEO_FRAMES = pa.schema(
    [
        ("frame", pa.int64()),  # frame index in video.mp4
        ("packet", pa.int64()),  # index of the FFMPEGPacket on its topic
        ("pts", pa.int64()),
        ("header_stamp_ns", pa.int64()),
        ("log_time_ns", pa.int64()),
        ("keyframe", pa.bool_()),
        ("packet_bytes", pa.int64()),
        # joined from the camera's meta topic by header stamp (null where no meta message matched)
        ("camera_time_ns", pa.int64()),
        ("exposure_time_us", pa.int64()),
        ("gain_db", pa.float32()),
        ("brightness", pa.int16()),
        ("line_status", pa.uint8()),
    ]
)

# Covariance matrices of standard messages: fixed-size lists of float64, row-major, as the message holds them.
COV3 = pa.list_(pa.float64(), 9)
COV6 = pa.list_(pa.float64(), 36)

IMU = pa.schema(
    [("header_stamp_ns", pa.int64()), ("log_time_ns", pa.int64())]
    + [(f"gyro_{a}_radps", pa.float64()) for a in "xyz"]
    + [(f"accel_{a}_mps2", pa.float64()) for a in "xyz"]
    + [(f"orientation_{a}", pa.float64()) for a in "xyzw"]
    + [("has_orientation", pa.bool_())]  # False where orientation_covariance[0] == -1 (REP 145)
    # the message's 3x3 covariances, row-major as sent (REP 145: [0] = -1 marks the quantity absent)
    + [("orientation_covariance_rad2", COV3), ("gyro_covariance_rad2ps2", COV3), ("accel_covariance_m2ps4", COV3)]
)

TIMEGROUP = pa.schema(
    [
        ("header_stamp_ns", pa.int64()),
        ("log_time_ns", pa.int64()),
        ("group_fields", pa.uint16()),
        ("timestartup_ns", pa.int64()),  # VectorNav clock, since boot
        ("timegps_ns", pa.int64()),
        ("gpstow_ns", pa.int64()),
        ("gpsweek", pa.uint16()),
        ("timesyncin_ns", pa.int64()),  # since the last SyncIn edge
        ("timegpspps_ns", pa.int64()),
        ("syncincnt", pa.int64()),
        ("syncoutcnt", pa.int64()),
    ]
)

NAVSATFIX = pa.schema(
    [
        ("header_stamp_ns", pa.int64()),
        ("log_time_ns", pa.int64()),
        ("latitude_deg", pa.float64()),
        ("longitude_deg", pa.float64()),
        ("altitude_m", pa.float64()),
        ("position_covariance_m2", COV3),  # 3x3 row-major, ENU, as sent
        ("position_covariance_type", pa.uint8()),
        ("status", pa.int8()),
        ("service", pa.uint16()),
    ]
)

ODOMETRY = pa.schema(
    [("header_stamp_ns", pa.int64()), ("log_time_ns", pa.int64()), ("frame_id", pa.string()),
     ("child_frame_id", pa.string())]
    + [(f"position_{a}_m", pa.float64()) for a in "xyz"]
    + [(f"orientation_{a}", pa.float64()) for a in "xyzw"]
    + [(f"linear_velocity_{a}_mps", pa.float64()) for a in "xyz"]
    + [(f"angular_velocity_{a}_radps", pa.float64()) for a in "xyz"]
    + [("pose_covariance", COV6), ("twist_covariance", COV6)]  # 6x6 row-major (x y z roll pitch yaw), as sent
)

CAN_FRAMES = pa.schema(
    [
        ("log_time_ns", pa.int64()),
        ("header_stamp_ns", pa.int64()),
        ("id", pa.uint32()),
        ("is_extended", pa.bool_()),
        ("is_rtr", pa.bool_()),
        ("is_error", pa.bool_()),
        ("dlc", pa.uint8()),
        ("data", pa.binary(8)),
    ]
)


def can_signals_schema(signal_columns: list[str]) -> pa.Schema:
    """Wide decoded-CAN table: times, id, then one float64 column `<MESSAGE>.<SIGNAL>` per DBC signal."""
    return pa.schema(
        [("log_time_ns", pa.int64()), ("header_stamp_ns", pa.int64()), ("id", pa.uint32())]
        + [(name, pa.float64()) for name in signal_columns]
    )


# --- clock_sync stage (`stages.clock_sync`): main-clock `t_ns` beside the device time it was mapped from -------

CLOCK_PULSES = pa.schema(
    [
        ("t_dev_ns", pa.int64()),  # pulse time on the sensor's clock (the host clock for `host`)
        ("t_ns", pa.int64()),  # main time of the pulse: second * 1e9
        ("second", pa.int64()),  # assigned main second
        # smoothed state (`stages.clock_sync.kalman`): t = t_ref + offset + (1 + skew) * (t_dev - t_dev_ref),
        # with t_dev_ref, t_ref the first row's t_dev_ns, t_ns
        ("offset_s", pa.float64()),
        ("skew", pa.float64()),
        ("offset_var_s2", pa.float64()),
        ("skew_var", pa.float64()),
        ("innovation_s", pa.float64()),  # forward-pass innovation and its variance S
        ("innovation_var_s2", pa.float64()),
        ("residual_ns", pa.int64()),  # t_ns minus the smoothed map at t_dev_ns
        ("rejected", pa.bool_()),  # skipped by the Kalman innovation gate
    ]
)

MAIN_TIME_FIELDS = [
    pa.field("t_ns", pa.int64()),  # main clock
    pa.field("extrapolated", pa.bool_()),  # mapped with the end state, outside the sensor's pulse span
]


def with_main_time(schema: pa.Schema, t_dev: bool = False) -> pa.Schema:
    """`schema` plus the clock_sync columns: `t_dev_ns` (when `t_dev`, the device time used), `t_ns`, `extrapolated`."""
    fields = ([pa.field("t_dev_ns", pa.int64())] if t_dev else []) + MAIN_TIME_FIELDS
    for f in fields:
        schema = schema.append(f)
    return schema


def _delta_encoded(schema: pa.Schema, name: str) -> pa.Schema:
    """`schema` with column `name` written DELTA_BINARY_PACKED (see the module docstring)."""
    return schema.set(schema.get_field_index(name), schema.field(name).with_metadata(_DELTA))


EVENTS_CD_MAIN = _delta_encoded(with_main_time(EVENTS_CD), "t_ns")
EVENTS_TRIGGER_MAIN = with_main_time(EVENTS_TRIGGER)
LIDAR_SCAN_INDEX_MAIN = LIDAR_SCAN_INDEX.append(pa.field("first_t_ns", pa.int64())).append(
    pa.field("last_t_ns", pa.int64())  # main time of the first / last mapped column (-1: none)
)
