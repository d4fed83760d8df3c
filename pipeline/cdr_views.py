"""Zero-copy views of the two high-rate byte-blob messages in ROS 2 CDR (EventPacket, Ouster PacketMsg), and
compiled views of the decode's other message types (`COMPILED_TYPES`, `pipeline.cdr_compiled`).

Why our own: rosbags deserialises every message into its generated dataclasses, ~25 us for these two types,
which was a fifth of a whole decode (15,000 EventPackets and 9,600 PacketMsgs in the 15 s mini bag). Both are a
few scalars and one uint8[] payload, so a view that reads the scalars with `struct` and the payload with
`np.frombuffer` (no copy, read-only like rosbags' arrays) does the same job in a few us. `BagReader.deserialize`
uses a view only for a ROS 2 bag whose definition of the type is ours field for field; anything else (ROS 1, an
IDL or different definition, big-endian CDR, a damaged bag read by salvage) goes through rosbags.

Layout: CDR (XCDR1) little endian, encapsulation header ``00 01 00 00``; a primitive is aligned to its size
(at most 8) counted from the byte after that header; a string is a uint32 length (including the terminating
NUL) and its bytes; a sequence is a uint32 count and its elements. A message that does not fit its bytes
raises ValueError naming the field, as rosbags raises on damaged CDR.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from pipeline.cdr_compiled import FieldDefs, compile_view

CDR_LE = b"\x00\x01"
_BASE = 4  # alignment origin: the byte after the encapsulation header
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iII")  # Header: stamp.sec int32, stamp.nanosec uint32, frame_id's length
_SIZE = struct.Struct("<II")  # height, width
_SEQ = struct.Struct("<QQ")  # seq, time_base


class Time(NamedTuple):
    """builtin_interfaces/msg/Time."""

    sec: int
    nanosec: int


class Header(NamedTuple):
    """std_msgs/msg/Header."""

    stamp: Time
    frame_id: str


class EventPacketView(NamedTuple):
    """event_camera_msgs/msg/EventPacket; `events` is a read-only uint8 view of the message bytes."""

    header: Header
    height: int
    width: int
    seq: int
    time_base: int
    encoding: str
    is_bigendian: bool
    events: np.ndarray


class PacketMsgView(NamedTuple):
    """ouster_sensor_msgs/msg/PacketMsg; `buf` is a read-only uint8 view of the message bytes (one UDP payload)."""

    buf: np.ndarray


def _align(pos: int, size: int) -> int:
    return pos + (-(pos - _BASE) % size)


def _u32(data: bytes, pos: int, field: str) -> int:
    if pos + 4 > len(data):
        raise ValueError(f"CDR message of {len(data)} B ends inside {field} (at byte {pos})")
    return int(_U32.unpack_from(data, pos)[0])


def _string(data: bytes, pos: int, n: int, field: str) -> str:
    """The string of length n (NUL included) at pos."""
    if n < 1 or pos + n > len(data) or data[pos + n - 1] != 0:
        raise ValueError(f"CDR message of {len(data)} B: string {field} of length {n} at byte {pos} does not fit")
    return data[pos:pos + n - 1].decode()


def _payload(data: bytes, pos: int, field: str) -> np.ndarray:
    pos = _align(pos, 4)
    n = _u32(data, pos, f"{field} length")
    if pos + 4 + n > len(data):
        raise ValueError(f"CDR message of {len(data)} B: {field} of {n} B at byte {pos + 4} does not fit")
    return np.frombuffer(data, dtype=np.uint8, count=n, offset=pos + 4)


def event_packet(data: bytes) -> EventPacketView:
    """View of one EventPacket message (CDR little endian)."""
    if len(data) < _BASE + _STAMP.size:
        raise ValueError(f"CDR message of {len(data)} B ends inside header")
    sec, nanosec, n = _STAMP.unpack_from(data, _BASE)
    pos = _BASE + _STAMP.size
    frame_id = _string(data, pos, n, "header.frame_id")
    pos = _align(pos + n, 4)
    if pos + _SIZE.size > len(data):
        raise ValueError(f"CDR message of {len(data)} B ends inside height/width")
    height, width = _SIZE.unpack_from(data, pos)
    pos = _align(pos + _SIZE.size, 8)
    if pos + _SEQ.size > len(data):
        raise ValueError(f"CDR message of {len(data)} B ends inside seq/time_base")
    seq, time_base = _SEQ.unpack_from(data, pos)
    pos += _SEQ.size
    n = _u32(data, pos, "encoding length")
    encoding = _string(data, pos + 4, n, "encoding")
    pos += 4 + n
    if pos >= len(data):
        raise ValueError(f"CDR message of {len(data)} B ends inside is_bigendian")
    is_bigendian = data[pos] != 0
    events = _payload(data, pos + 1, "events")
    return EventPacketView(Header(Time(sec, nanosec), frame_id), height, width, seq, time_base, encoding,
                           is_bigendian, events)


def packet_msg(data: bytes) -> PacketMsgView:
    """View of one Ouster PacketMsg message (CDR little endian)."""
    return PacketMsgView(_payload(data, _BASE, "buf"))


VIEWS: dict[str, Callable[[bytes], Any]] = {
    "event_camera_msgs/msg/EventPacket": event_packet,
    "ouster_sensor_msgs/msg/PacketMsg": packet_msg,
}
"""Message type -> its view, for CDR little-endian data (check `data[:2] == CDR_LE` first)."""

COMPILED_TYPES = (
    "sensor_msgs/msg/Imu", "sensor_msgs/msg/NavSatFix", "nav_msgs/msg/Odometry", "vectornav_msgs/msg/TimeGroup",
    "ouster_http_node/msg/TimeStatus", "can_msgs/msg/Frame", "flir_camera_msgs/msg/ImageMetaData",
    "ffmpeg_image_transport_msgs/msg/FFMPEGPacket",
)
"""The decode's table, CAN and video message types, read with a compiled view where the bag's definition is ours
(rosbags takes 6-15 us a message for these, the view 1-3 us)."""

_COMPILED: dict[str, Callable[[bytes], Any] | None] = {}


def compiled_view(msgtype: str, fielddefs: FieldDefs) -> Callable[[bytes], Any] | None:
    """The compiled view of `msgtype` (one of `COMPILED_TYPES`) as our typestore's `fielddefs` define it, built
    once per process; None when a field is one `pipeline.cdr_compiled` does not read."""
    if msgtype not in _COMPILED:
        _COMPILED[msgtype] = compile_view(msgtype, fielddefs)
    return _COMPILED[msgtype]
