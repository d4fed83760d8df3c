"""Zero-copy CDR views (pipeline.cdr_views): equal to rosbags field by field, damage raises, used only when
the bag's definition is ours."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipeline.bags import BagReader
from pipeline.cdr_views import VIEWS, event_packet, packet_msg
from schemas.messages import rig_typestore

EVENT_PACKET = "event_camera_msgs/msg/EventPacket"
PACKET_MSG = "ouster_sensor_msgs/msg/PacketMsg"
STORE = rig_typestore()


def _event_packet(frame_id: str, encoding: str, n_bytes: int, seq: int) -> Any:
    t = STORE.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=-3 + seq, nanosec=999_999_999),
                                      frame_id=frame_id)
    events = np.arange(n_bytes, dtype=np.uint64).astype(np.uint8)
    return t[EVENT_PACKET](header=header, height=720, width=1280, seq=2**40 + seq, time_base=7 * seq,
                           encoding=encoding, is_bigendian=bool(seq % 2), events=events)


def _assert_event_packet_equal(view: Any, ref: Any) -> None:
    assert (view.header.stamp.sec, view.header.stamp.nanosec) == (ref.header.stamp.sec, ref.header.stamp.nanosec)
    assert view.header.frame_id == ref.header.frame_id
    for field in ("height", "width", "seq", "time_base", "encoding", "is_bigendian"):
        assert getattr(view, field) == getattr(ref, field), field
    assert view.events.dtype == np.uint8 and not view.events.flags.writeable
    np.testing.assert_array_equal(view.events, ref.events)


# every frame_id / encoding length mod 4 and 8 moves the alignment of the fields after it
CASES = [(frame_id, encoding, n) for frame_id in ("", "e", "ev0", "event_camera_0", "cam_1234")
         for encoding in ("evt3", "evt2", "libcaer_cmp", "") for n in (0, 1, 6, 4097)]


@pytest.mark.parametrize(("frame_id", "encoding", "n_bytes"), CASES)
def test_event_packet_view_equals_rosbags(frame_id: str, encoding: str, n_bytes: int) -> None:
    msg = _event_packet(frame_id, encoding, n_bytes, seq=len(frame_id) + n_bytes)
    data = bytes(STORE.serialize_cdr(msg, EVENT_PACKET))
    _assert_event_packet_equal(event_packet(data), STORE.deserialize_cdr(data, EVENT_PACKET))


@pytest.mark.parametrize("n_bytes", [0, 1, 48, 12544])
def test_packet_msg_view_equals_rosbags(n_bytes: int) -> None:
    msg = STORE.types[PACKET_MSG](buf=np.arange(n_bytes, dtype=np.uint64).astype(np.uint8))
    data = bytes(STORE.serialize_cdr(msg, PACKET_MSG))
    view = packet_msg(data)
    np.testing.assert_array_equal(view.buf, STORE.deserialize_cdr(data, PACKET_MSG).buf)
    assert not view.buf.flags.writeable


def test_every_truncation_raises_value_error() -> None:
    for view, data in (
        (event_packet, bytes(STORE.serialize_cdr(_event_packet("event_camera_0", "evt3", 9, 1), EVENT_PACKET))),
        (packet_msg, bytes(STORE.serialize_cdr(STORE.types[PACKET_MSG](buf=np.ones(9, np.uint8)), PACKET_MSG))),
    ):
        view(data)
        # the payload is last and CDR pads nothing after it, so every shorter cut ends inside a field
        for cut in range(len(data)):
            with pytest.raises(ValueError, match="CDR message"):
                view(data[:cut])


def test_a_string_without_its_nul_raises() -> None:
    data = bytearray(STORE.serialize_cdr(_event_packet("event_camera_0", "evt3", 4, 1), EVENT_PACKET))
    data[4 + 12 + len("event_camera_0")] = ord("x")  # the frame_id's terminating NUL
    with pytest.raises(ValueError, match=r"header\.frame_id"):
        event_packet(bytes(data))


def test_views_on_a_real_driver_bag_equal_rosbags(fixtures_dir: Path) -> None:
    """The event_camera driver's own ROS 2 bag (IMX636): every message through the reader equals rosbags."""
    bag_dir = fixtures_dir / "evt3_ros2_db3_hd_trigger"
    with BagReader(bag_dir) as reader:
        assert EVENT_PACKET in reader._views  # the bag's definition is ours
        n = 0
        for msg in reader.messages(raw=True):
            if msg.msgtype != EVENT_PACKET:
                continue
            view = reader.deserialize(msg.data, msg.msgtype)
            assert isinstance(view, tuple)  # the view, not rosbags' dataclass
            _assert_event_packet_equal(view, STORE.deserialize_cdr(msg.data, msg.msgtype))
            n += 1
    assert n == 105


def test_views_are_only_for_our_types() -> None:
    assert set(VIEWS) == {EVENT_PACKET, PACKET_MSG}


def test_a_bag_with_another_definition_is_read_by_rosbags(tmp_path: Path) -> None:
    """An EventPacket definition with an extra field: no view, the bag's own definition decodes it."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from pipeline.bags import BagWriter

    store = get_typestore(Stores.ROS2_JAZZY)
    other = ("std_msgs/Header header\nuint32 height\nuint32 width\nuint64 seq\nuint64 time_base\nstring encoding\n"
             "uint16 extra\nbool is_bigendian\nuint8[] events\n")
    store.register(get_types_from_msg(other, EVENT_PACKET))
    t = store.types
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="e")
    msg = t[EVENT_PACKET](header=header, height=1, width=2, seq=3, time_base=4, encoding="evt3", extra=9,
                          is_bigendian=False, events=np.arange(6, dtype=np.uint8))
    with BagWriter(tmp_path / "bag", store) as bag:
        bag.add_topic("/e", EVENT_PACKET)
        bag.write("/e", 1, msg)
    with BagReader(tmp_path / "bag") as reader:
        assert EVENT_PACKET not in reader._views and reader.schema_conflicts[EVENT_PACKET]
        raw = next(reader.messages(raw=True))
        decoded = reader.deserialize(raw.data, raw.msgtype)
        assert decoded.extra == 9 and decoded.seq == 3
