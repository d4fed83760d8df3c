"""Compiled CDR views (pipeline.cdr_views, pipeline.cdr_compiled): equal to rosbags field by field, damage
raises, used only when the bag's definition is ours."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipeline.bags import BagReader
from pipeline.cdr_compiled import compile_view
from pipeline.cdr_views import VIEW_TYPES, compiled_view
from schemas.messages import custom_msg_texts, rig_typestore

EVENT_PACKET = "event_camera_msgs/msg/EventPacket"
PACKET_MSG = "ouster_sensor_msgs/msg/PacketMsg"
STORE = rig_typestore()
event_packet = compiled_view(EVENT_PACKET, STORE.fielddefs)
packet_msg = compiled_view(PACKET_MSG, STORE.fielddefs)
assert event_packet is not None and packet_msg is not None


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


def test_views_are_only_for_the_decodes_types_and_each_compiles() -> None:
    assert set(VIEW_TYPES) == {
        EVENT_PACKET, PACKET_MSG, "sensor_msgs/msg/Imu", "sensor_msgs/msg/NavSatFix", "nav_msgs/msg/Odometry",
        "vectornav_msgs/msg/TimeGroup", "ouster_http_node/msg/TimeStatus", "can_msgs/msg/Frame",
        "flir_camera_msgs/msg/ImageMetaData", "ffmpeg_image_transport_msgs/msg/FFMPEGPacket"}
    assert all(compiled_view(t, STORE.fielddefs) is not None for t in VIEW_TYPES)


_DTYPES = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
           "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64,
           "uint64": np.uint64, "float32": np.float32, "float64": np.float64}


def _random_value(desc: tuple[int, Any], rng: np.random.Generator) -> Any:
    node, detail = desc
    if node == 2:  # a nested message
        return _random_message(detail, rng)
    if node == 1 and detail[0] == "string":
        return "".join(chr(c) for c in rng.integers(97, 123, int(rng.integers(0, 11))))
    if node == 1:
        dtype = np.dtype(_DTYPES[detail[0]])
        if dtype.kind == "b":
            return bool(rng.integers(0, 2))
        if dtype.kind == "f":
            return float(dtype.type(rng.normal() * 1e3))
        info = np.iinfo(dtype)
        return int(rng.integers(info.min, info.max, endpoint=True, dtype=np.int64 if info.min < 0 else np.uint64))
    sub, count = detail
    n = count if node == 3 else int(rng.integers(0, 40))
    values = [_random_value(sub, rng) for _ in range(n)]
    return np.array(values, dtype=_DTYPES[sub[1][0]])


def _random_message(msgtype: str, rng: np.random.Generator) -> Any:
    _consts, fields = STORE.fielddefs[msgtype][:2]
    return STORE.types[msgtype](**{name: _random_value(desc, rng) for name, desc in fields})


def _assert_same(view: Any, ref: Any, path: str) -> None:
    """The view's value equals rosbags' (a fixed array as a tuple, a uint8[] as a read-only array)."""
    if hasattr(ref, "__msgtype__"):
        _consts, fields = STORE.fielddefs[ref.__msgtype__][:2]
        for name, _desc in fields:
            _assert_same(getattr(view, name), getattr(ref, name), f"{path}.{name}")
        for name, _type, value in _consts:
            assert getattr(type(view), name) == value, f"{path}.{name}"
    elif isinstance(ref, np.ndarray):
        assert isinstance(view, tuple | np.ndarray), path
        np.testing.assert_array_equal(np.asarray(view), ref, err_msg=path)
        if isinstance(view, np.ndarray):
            assert not view.flags.writeable, path
    else:
        assert type(view) is type(ref) and view == ref, (path, view, ref)


@pytest.mark.parametrize("msgtype", VIEW_TYPES)
def test_compiled_views_equal_rosbags(msgtype: str) -> None:
    """Random values, strings of every length 0-10 (each moves the alignment of what follows)."""
    view = compiled_view(msgtype, STORE.fielddefs)
    assert view is not None
    rng = np.random.default_rng(len(msgtype))
    for _ in range(60):
        data = bytes(STORE.serialize_cdr(_random_message(msgtype, rng), msgtype))
        _assert_same(view(data), STORE.deserialize_cdr(data, msgtype), msgtype)


@pytest.mark.parametrize("msgtype", VIEW_TYPES)
def test_every_truncation_of_a_compiled_view_raises_value_error(msgtype: str) -> None:
    view = compiled_view(msgtype, STORE.fielddefs)
    assert view is not None
    data = bytes(STORE.serialize_cdr(_random_message(msgtype, np.random.default_rng(1)), msgtype))
    last = len(data) - 1  # the last field's last byte; CDR pads nothing after it
    for cut in range(last + 1):
        with pytest.raises(ValueError, match=f"CDR message {msgtype}"):
            view(data[:cut])


def test_types_with_fields_the_compiler_does_not_read_get_no_view() -> None:
    for msgtype in ("sensor_msgs/msg/PointCloud2", "std_msgs/msg/Float64MultiArray", "sensor_msgs/msg/JointState",
                    "diagnostic_msgs/msg/DiagnosticArray"):
        assert compile_view(msgtype, STORE.fielddefs) is None, msgtype
    assert compile_view("pkg/msg/Unknown", STORE.fielddefs) is None


def test_the_decode_types_of_the_mini_bag_read_through_views_equal_rosbags(mini_run: Path) -> None:
    with BagReader(mini_run / "bag") as reader:
        present = {summary.msgtype for summary in reader.topics.values()} & set(VIEW_TYPES)
        assert len(present) >= 6 and present <= reader._views.keys()
        for msg in reader.messages(raw=True):
            if msg.msgtype in present:
                _assert_same(reader.deserialize(msg.data, msg.msgtype),
                             STORE.deserialize_cdr(msg.data, msg.msgtype), msg.msgtype)


def test_a_nested_definition_that_differs_from_ours_gets_no_compiled_view(tmp_path: Path) -> None:
    """TimeGroup as ours at the top level, but its nested TimeUTC with another field order: rosbags reads it."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from pipeline.bags import BagWriter

    group = "vectornav_msgs/msg/TimeGroup"
    store = get_typestore(Stores.ROS2_JAZZY)
    ours = {name: text for name, text in custom_msg_texts().items() if name.startswith("vectornav_msgs/")}
    ours["vectornav_msgs/msg/TimeUTC"] = ("uint8 month\nint8 year\nuint8 day\nuint8 hour\nuint8 min\nuint8 sec\n"
                                          "uint16 ms\n")
    for name, text in ours.items():
        store.register(get_types_from_msg(text, name))
    msg = _random_message_in(store, group)
    with BagWriter(tmp_path / "bag", store) as bag:
        bag.add_topic("/t", group)
        bag.write("/t", 1, msg)
    with BagReader(tmp_path / "bag") as reader:
        assert group not in reader._views
        raw = next(reader.messages(raw=True))
        decoded = reader.deserialize(raw.data, raw.msgtype)
        assert (decoded.timeutc.month, decoded.timeutc.year) == (msg.timeutc.month, msg.timeutc.year)


def _random_message_in(store: Any, msgtype: str) -> Any:
    t = store.types
    utc = t["vectornav_msgs/msg/TimeUTC"](month=7, year=-3, day=2, hour=1, min=5, sec=6, ms=700)
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id="vn")
    return t[msgtype](header=header, group_fields=3, timestartup=10, timegps=11, gpstow=12, gpsweek=13,
                      timesyncin=14, timegpspps=15, timeutc=utc, syncincnt=16, syncoutcnt=17,
                      timestatus=t["vectornav_msgs/msg/TimeStatus"](time_ok=1, date_ok=1, utctime_ok=0))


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
