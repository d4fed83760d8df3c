"""Which messages `BagReader.deserialize` reads through a view compiled from their definition, not rosbags.

Why: rosbags deserialises every message into its generated dataclasses: about 25 us for an EventPacket or an
Ouster PacketMsg (a few scalars and one uint8[] payload), 6-15 us for an Imu, a VectorNav TimeGroup or a CAN frame
inside a decode pass; these types are every message of the mini bag. A view compiled from the type's definition
(`pipeline.cdr_compiled`: one `struct` per run of fixed-size fields, a payload as a read-only numpy view of the
message bytes, no copy) does the same job in 1-3 us. `BagReader` uses a view only for a ROS 2 bag whose
definition of the type, and of every type nested in it, is ours; anything else (ROS 1, an IDL or different
definition, big-endian CDR, a damaged bag read by salvage) goes through rosbags.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pipeline.cdr_compiled import FieldDefs, compile_view

CDR_LE = b"\x00\x01"  # the encapsulation header of little-endian CDR: the only one the views read

VIEW_TYPES = (
    "event_camera_msgs/msg/EventPacket", "ouster_sensor_msgs/msg/PacketMsg",
    "sensor_msgs/msg/Imu", "sensor_msgs/msg/NavSatFix", "nav_msgs/msg/Odometry", "vectornav_msgs/msg/TimeGroup",
    "ouster_http_node/msg/TimeStatus", "can_msgs/msg/Frame", "flir_camera_msgs/msg/ImageMetaData",
    "ffmpeg_image_transport_msgs/msg/FFMPEGPacket",
)
"""The decode's message types, read through a view where the bag defines them as we do."""

_COMPILED: dict[str, Callable[[bytes], Any] | None] = {}


def compiled_view(msgtype: str, fielddefs: FieldDefs) -> Callable[[bytes], Any] | None:
    """The view of `msgtype` (one of `VIEW_TYPES`) as our typestore's `fielddefs` define it, built once per
    process; None when a field is one `pipeline.cdr_compiled` does not read. Check `data[:2] == CDR_LE` before
    calling it."""
    if msgtype not in _COMPILED:
        _COMPILED[msgtype] = compile_view(msgtype, fielddefs)
    return _COMPILED[msgtype]
