"""Bag access: custom-type round trips (ours and mcap-ros2-support), fixture counts, salvage of cut bags."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from app.cli import octo
from pipeline.bags import BagReader, BagWriter
from pipeline.errors import BagError, BagTruncatedError
from schemas.messages import CUSTOM_TYPES, rig_typestore


def _header(store, sec: int, nsec: int, frame: str):
    Time = store.types["builtin_interfaces/msg/Time"]
    return store.types["std_msgs/msg/Header"](stamp=Time(sec=sec, nanosec=nsec), frame_id=frame)


def _sample_messages(store) -> dict[str, tuple[str, object]]:
    """One non-trivial message of every custom top-level type, keyed by topic."""
    t = store.types
    h = _header(store, 12, 345_678_901, "frame")
    return {
        "/events": (
            "event_camera_msgs/msg/EventPacket",
            t["event_camera_msgs/msg/EventPacket"](
                header=h,
                height=240,
                width=320,
                seq=7,
                time_base=0,
                encoding="evt3",
                is_bigendian=False,
                events=np.arange(64, dtype=np.uint8),
            ),
        ),
        "/video": (
            "ffmpeg_image_transport_msgs/msg/FFMPEGPacket",
            t["ffmpeg_image_transport_msgs/msg/FFMPEGPacket"](
                header=h,
                width=480,
                height=360,
                encoding="hevc;yuv420p;bgr8;bgr8",
                pts=42,
                flags=1,
                is_bigendian=False,
                data=np.frombuffer(b"\x00\x00\x00\x01\x40\x01", dtype=np.uint8),
            ),
        ),
        "/lidar": (
            "ouster_sensor_msgs/msg/PacketMsg",
            t["ouster_sensor_msgs/msg/PacketMsg"](buf=np.arange(200, dtype=np.uint8)),
        ),
        "/meta": (
            "flir_camera_msgs/msg/ImageMetaData",
            t["flir_camera_msgs/msg/ImageMetaData"](
                header=h,
                camera_time=123_456_789_012,
                brightness=-3,
                exposure_time=4000,
                max_exposure_time=8000,
                line_status=4,
                gain=3.5,
            ),
        ),
        "/time_status": (
            "ouster_http_node/msg/TimeStatus",
            t["ouster_http_node/msg/TimeStatus"](
                stamp=h.stamp,
                timestamp_time=987_654_321_000,
                sync_pulse_locked=True,
                diagnostics_count=5,
                diagnostics_count_unfiltered=6,
                time_options_sync_pulse_in=1,
            ),
        ),
        "/vn_time": (
            "vectornav_msgs/msg/TimeGroup",
            t["vectornav_msgs/msg/TimeGroup"](
                header=h,
                group_fields=0x0102,
                timestartup=5_000_000_000,
                timegps=1,
                gpstow=2,
                gpsweek=3,
                timesyncin=2_500_000,
                timegpspps=4,
                timeutc=t["vectornav_msgs/msg/TimeUTC"](
                    year=26, month=12, day=12, hour=8, min=1, sec=2, ms=3
                ),
                syncincnt=9,
                syncoutcnt=10,
                timestatus=t["vectornav_msgs/msg/TimeStatus"](time_ok=1, date_ok=0, utctime_ok=1),
            ),
        ),
        "/can": (
            "can_msgs/msg/Frame",
            t["can_msgs/msg/Frame"](
                header=h,
                id=0x215,
                is_rtr=False,
                is_extended=False,
                is_error=False,
                dlc=8,
                data=np.array([1, 2, 3, 4, 5, 6, 7, 8], dtype=np.uint8),
            ),
        ),
    }


def _as_plain(value):
    """Message -> nested plain Python values, comparable across rosbags objects and mcap_ros2 objects."""
    if isinstance(value, np.ndarray | bytes | bytearray | memoryview):
        return bytes(np.asarray(value, dtype=np.uint8).tobytes()) if not isinstance(value, bytes) else value
    if isinstance(value, list | tuple):
        return [_as_plain(v) for v in value]
    if isinstance(value, float | np.floating):
        return round(float(value), 5)
    if isinstance(value, int | str | bool | np.integer):
        return value.item() if isinstance(value, np.integer) else value
    slots = getattr(value, "__slots__", None) or getattr(value, "__dataclass_fields__", None)
    if slots is None:
        slots = [k for k in vars(value) if not k.startswith("_")]
    return {k: _as_plain(getattr(value, k)) for k in slots if k != "__msgtype__"}


def test_every_custom_type_round_trips_through_our_writer_and_both_readers(tmp_path: Path) -> None:
    store = rig_typestore()
    samples = _sample_messages(store)
    top_level = {msgtype for msgtype, _ in samples.values()}
    nested_only = {"vectornav_msgs/msg/TimeUTC", "vectornav_msgs/msg/TimeStatus"}
    assert top_level | nested_only == set(CUSTOM_TYPES)

    out = tmp_path / "bag"
    with BagWriter(out) as bag:
        for i, (topic, (msgtype, msg)) in enumerate(samples.items()):
            bag.add_topic(topic, msgtype)
            bag.write(topic, 1_000 + i, msg)

    with BagReader(out) as reader:
        got = {m.topic: m.data for m in reader.messages(raw=False)}
        assert not reader.schema_conflicts
    assert set(got) == set(samples)
    for topic, (_, msg) in samples.items():
        assert _as_plain(got[topic]) == _as_plain(msg), topic

    with bag.mcap_path.open("rb") as f:
        mcap_reader = make_reader(f, decoder_factories=[DecoderFactory()])
        theirs = {ch.topic: dec for _, ch, _, dec in mcap_reader.iter_decoded_messages()}
    assert set(theirs) == set(samples)
    for topic, (_, msg) in samples.items():
        assert _as_plain(theirs[topic]) == _as_plain(msg), topic


def test_writer_is_deterministic(tmp_path: Path) -> None:
    def write(path: Path) -> bytes:
        store = rig_typestore()
        with BagWriter(path, store) as bag:
            for topic, (msgtype, msg) in _sample_messages(store).items():
                bag.add_topic(topic, msgtype)
                bag.write(topic, 5, msg)
        return bag.mcap_path.read_bytes()

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    assert write(tmp_path / "a" / "bag") == write(tmp_path / "b" / "bag")


def test_topic_filter_and_time_order(tmp_path: Path) -> None:
    store = rig_typestore()
    out = tmp_path / "bag"
    packet = store.types["ouster_sensor_msgs/msg/PacketMsg"]
    with BagWriter(out, store) as bag:
        bag.add_topic("/a", "ouster_sensor_msgs/msg/PacketMsg")
        bag.add_topic("/b", "ouster_sensor_msgs/msg/PacketMsg")
        for i in range(50):
            bag.write("/a" if i % 2 else "/b", 1_000 * (50 - i), packet(buf=np.full(4, i, np.uint8)))
    with BagReader(out) as reader:
        times = [m.log_time_ns for m in reader.messages(["/a"])]
        assert times == sorted(times) and len(times) == 25
        assert {m.topic for m in reader.messages(["/a"])} == {"/a"}
        assert reader.topics["/b"].count == 25


def _write_many(out: Path, n: int) -> None:
    store = rig_typestore()
    packet = store.types["ouster_sensor_msgs/msg/PacketMsg"]
    rng = np.random.default_rng(0)
    with BagWriter(out, store) as bag:
        bag.add_topic("/lidar_packets", "ouster_sensor_msgs/msg/PacketMsg")
        for i in range(n):
            buf = rng.integers(0, 255, 4096, dtype=np.uint8)
            buf[:8] = np.frombuffer(np.int64(i).tobytes(), np.uint8)
            bag.write("/lidar_packets", 1_000_000 * (i + 1), packet(buf=buf))


def test_salvage_of_a_bag_cut_inside_a_chunk(tmp_path: Path) -> None:
    out = tmp_path / "bag"
    _write_many(out, 1500)
    mcap = out / "bag.mcap"
    with mcap.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 4
    cut_chunk = chunks[len(chunks) // 2]
    cut_at = cut_chunk.chunk_start_offset + cut_chunk.chunk_length // 2
    os.truncate(mcap, cut_at)

    seen = []
    with BagReader(out) as reader, pytest.raises(BagTruncatedError) as info:
        assert reader.is_salvage
        for msg in reader.messages(raw=False):
            seen.append(int(np.frombuffer(bytes(msg.data.buf[:8]), np.int64)[0]))
    err = info.value
    assert seen == list(range(len(seen)))  # every message before the damage, in order
    last_intact = chunks[len(chunks) // 2 - 1]
    assert seen[-1] == last_intact.message_end_time // 1_000_000 - 1  # up to the end of the last intact chunk
    assert err.offset == cut_chunk.chunk_start_offset  # the damaged chunk starts where reading stopped
    assert err.messages_read == len(seen)
    assert str(mcap) in str(err) and str(cut_chunk.chunk_start_offset) in str(err)


def test_bad_paths_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="no such file"):
        BagReader(tmp_path / "missing")
    junk = tmp_path / "x.txt"
    junk.write_text("hi")
    with pytest.raises(BagError, match="unsupported bag file type"):
        BagReader(junk)
    (tmp_path / "emptydir").mkdir()
    with pytest.raises(BagError, match=r"metadata\.yaml"), BagReader(tmp_path / "emptydir") as bag:
        list(bag.messages())


def test_embedded_definition_wins_and_conflict_is_reported(tmp_path: Path) -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    other = "std_msgs/Header header\nuint32 id\nuint8 dlc\nuint8[8] data\n"
    store.register(get_types_from_msg(other, "can_msgs/msg/Frame"))
    frame = store.types["can_msgs/msg/Frame"]
    out = tmp_path / "bag"
    with BagWriter(out, store) as bag:
        bag.add_topic("/can", "can_msgs/msg/Frame")
        bag.write("/can", 1, frame(header=_header(store, 1, 2, ""), id=5, dlc=1, data=np.zeros(8, np.uint8)))
    with BagReader(out) as reader:
        msg = next(reader.messages(raw=False)).data
        assert msg.id == 5 and not hasattr(msg, "is_rtr")  # decoded with the bag's own definition
        diffs = reader.schema_conflicts["can_msgs/msg/Frame"]
        assert any("is_rtr" in d for d in diffs)


EVT3_FIXTURE = "evt3_ros2_db3_hd_trigger"
ROS1_FIXTURE = "ros1_bag_husky_imu_navsat_odom/test1.bag"
ROS1_COUNTS = {"/imu/data": 11_865, "/fix": 989, "/husky_velocity_controller/odom": 3_952}


def test_fixture_counts_through_the_api(fixtures_dir: Path) -> None:
    with BagReader(fixtures_dir / EVT3_FIXTURE) as bag:
        assert bag.topics["/event_camera/events"].count == 105
        assert bag.topics["/event_camera/events"].msgtype == "event_camera_msgs/msg/EventPacket"
        first = next(bag.messages(raw=False)).data
        assert first.encoding == "evt3" and first.width == 1280 and first.height == 720
    with BagReader(fixtures_dir / ROS1_FIXTURE) as bag:
        assert {k: v.count for k, v in bag.topics.items()} == ROS1_COUNTS
        stats = bag.scan_topics()
        assert {k: v.count for k, v in stats.items()} == ROS1_COUNTS
        imu = next(bag.messages(["/imu/data"], raw=False)).data
        assert imu.header.frame_id == "imu_link"


def test_fixture_counts_through_octo_info(fixtures_dir: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(octo, ["info", str(fixtures_dir / EVT3_FIXTURE)])
    assert result.exit_code == 0, result.output
    line = next(ln for ln in result.output.splitlines() if ln.startswith("/event_camera/events"))
    assert line.split()[1:3] == ["event_camera_msgs/msg/EventPacket", "105"]
    result = runner.invoke(octo, ["info", str(fixtures_dir / ROS1_FIXTURE)])
    assert result.exit_code == 0, result.output
    counts = {ln.split()[0]: int(ln.split()[2]) for ln in result.output.splitlines() if ln.startswith("/")}
    assert counts == ROS1_COUNTS
    assert "duration:  395.3" in result.output


# ------------------------------------------------------------------ schema encodings (ros2idl, nested ros2msg)
_EVENT_PACKET_IDL = """================================================================================
IDL: event_camera_msgs/msg/EventPacket
// generated from rosidl_adapter/resource/msg.idl.em
#include "std_msgs/msg/Header.idl"

module event_camera_msgs {
  module msg {
    @verbatim (language="comment", text=
      "one packet of events")
    struct EventPacket {
      std_msgs::msg::Header header;
      uint32 height;
      uint32 width;
      uint64 seq;
      uint64 time_base;
      string encoding;
      boolean is_bigendian;
      sequence<uint8> events;
    };
  };
};
================================================================================
IDL: std_msgs/msg/Header
#include "builtin_interfaces/msg/Time.idl"

module std_msgs {
  module msg {
    struct Header {
      builtin_interfaces::msg::Time stamp;
      string frame_id;
    };
  };
};
================================================================================
IDL: builtin_interfaces/msg/Time
module builtin_interfaces {
  module msg {
    struct Time {
      int32 sec;
      uint32 nanosec;
    };
  };
};
"""
_EVENT_PACKET_MSG = """std_msgs/Header header
uint32 height
uint32 width
uint64 seq
uint64 time_base
string encoding
bool is_bigendian
uint8[] events
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


def write_schema_mcap(path: Path, encoding: str, n: int = 5, extra: tuple[str, str, bytes] | None = None,
                      cut: int | None = None) -> list:
    """A valid ros2-profile MCAP with one EventPacket topic whose schema is `ros2idl` (as rosidl writes it, with
    #include lines) or nested `ros2msg`; `extra` adds a topic (topic, schema encoding, schema bytes);
    `cut` keeps only that many bytes (a recording cut short)."""
    from mcap.writer import Writer

    store = rig_typestore()
    data = (_EVENT_PACKET_IDL if encoding == "ros2idl" else _EVENT_PACKET_MSG).encode()
    msgs = []
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema(name="event_camera_msgs/msg/EventPacket", encoding=encoding, data=data)
        cid = w.register_channel(topic="/ev", message_encoding="cdr", schema_id=sid)
        if extra is not None:
            xsid = w.register_schema(name="my_msgs/msg/Thing", encoding=extra[1], data=extra[2])
            xcid = w.register_channel(topic=extra[0], message_encoding="cdr", schema_id=xsid)
            w.add_message(channel_id=xcid, log_time=1, publish_time=1, data=b"\x00\x01\x00\x00")
        for i in range(n):
            m = store.types["event_camera_msgs/msg/EventPacket"](
                header=_header(store, 1, i, "0109"), height=720, width=1280, seq=i, time_base=0, encoding="evt3",
                is_bigendian=False, events=np.arange(i + 4, dtype=np.uint8))
            msgs.append(m)
            w.add_message(channel_id=cid, log_time=10 + i, publish_time=10 + i,
                          data=store.serialize_cdr(m, "event_camera_msgs/msg/EventPacket"))
        w.finish()
    if cut is not None:
        path.write_bytes(path.read_bytes()[:cut])
    return msgs


@pytest.mark.parametrize("encoding", ["ros2idl", "ros2msg"])
def test_ros2idl_and_nested_ros2msg_schemas_are_parsed(tmp_path: Path, encoding: str) -> None:
    path = tmp_path / "x.mcap"
    sent = write_schema_mcap(path, encoding)
    with BagReader(path) as bag:
        assert not bag.is_salvage and bag.unsupported == {}
        assert bag.topics["/ev"].count == 5 and bag.topics["/ev"].msgtype == "event_camera_msgs/msg/EventPacket"
        got = list(bag.messages(raw=False))
    assert [m.data.seq for m in got] == [m.seq for m in sent]
    assert all(np.array_equal(g.data.events, m.events) for g, m in zip(got, sent, strict=True))
    assert got[0].data.header.frame_id == "0109"


def test_unparseable_schema_is_reported_by_topic_and_the_rest_reads(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    write_schema_mcap(path, "ros2idl", extra=("/thing", "ros2idl", b"this is not IDL"))
    with BagReader(path) as bag:
        assert set(bag.unsupported) == {"/thing"} and "my_msgs/msg/Thing" in bag.unsupported["/thing"]
        assert [m.topic for m in bag.messages()] == ["/ev"] * 5
    result = CliRunner().invoke(octo, ["info", str(path)])
    assert result.exit_code == 0 and "truncated" not in result.output
    assert "topic /thing (1 messages) is not decodable" in result.output
    other = tmp_path / "y.mcap"
    write_schema_mcap(other, "ros2msg", extra=("/proto", "protobuf", b"\x00"))
    with BagReader(other) as bag:
        assert "encoding 'protobuf' is not supported" in bag.unsupported["/proto"]


@pytest.mark.parametrize("encoding", ["ros2idl", "ros2msg"])
def test_cut_mcap_is_salvaged_with_its_own_idl_or_nested_msg_types(tmp_path: Path, encoding: str) -> None:
    path = tmp_path / "x.mcap"
    write_schema_mcap(path, encoding, n=50)
    size = path.stat().st_size
    write_schema_mcap(path, encoding, n=50, cut=size - 400)
    with BagReader(path) as bag, pytest.raises(BagTruncatedError):
        assert bag.is_salvage
        seqs = []
        for m in bag.messages(raw=False):
            seqs.append(m.data.seq)
    assert seqs == list(range(len(seqs))) and len(seqs) > 10


def test_empty_bag_file_says_empty(tmp_path: Path) -> None:
    for name in ("x.mcap", "x.bag"):
        (tmp_path / name).write_bytes(b"")
        with pytest.raises(BagError, match="empty") as err, BagReader(tmp_path / name):
            pass
        assert "truncated" not in str(err.value)
        result = CliRunner().invoke(octo, ["info", str(tmp_path / name)])
        assert result.exit_code != 0 and "empty" in result.output


# ------------------------------------------------------------------ damaged ROS 1 and sqlite3 bags
def _raw_messages(path: Path) -> tuple[list[tuple[str, int, bytes]], BagTruncatedError | None]:
    got, damage = [], None
    with BagReader(path) as bag:
        try:
            for m in bag.messages(raw=True):
                got.append((m.topic, m.log_time_ns, bytes(m.data)))
        except BagTruncatedError as err:
            damage = err
    return got, damage


def test_cut_ros1_bag_delivers_its_readable_part_and_names_the_damage(fixtures_dir: Path, tmp_path: Path) -> None:
    src = fixtures_dir / "ros1_bag_husky_imu_navsat_odom" / "test1.bag"
    whole, none = _raw_messages(src)
    assert none is None and len(whole) == 16_806
    cut = tmp_path / "cut.bag"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    got, damage = _raw_messages(cut)
    assert damage is not None and damage.messages_read == len(got) > 5000
    assert "cut short" in str(damage) and str(cut) in str(damage)
    # file order = record order for a recorder: the salvaged messages are the first ones of each topic
    for topic in {t for t, _, _ in got}:
        mine = [m for m in got if m[0] == topic]
        assert mine == [m for m in whole if m[0] == topic][: len(mine)]
    with BagReader(cut) as bag:
        msg = next(bag.messages(["/imu/data"], raw=False))
    assert msg.msgtype == "sensor_msgs/msg/Imu" and abs(msg.data.linear_acceleration.y) > 5
    result = CliRunner().invoke(octo, ["info", str(cut)])
    assert result.exit_code == 1 and "/imu/data" in result.output and "cut short" in result.output


def test_cut_db3_bag_delivers_its_readable_part_and_names_the_damage(fixtures_dir: Path, tmp_path: Path) -> None:
    src = fixtures_dir / "evt3_ros2_db3_hd_trigger"
    whole, none = _raw_messages(src)
    assert none is None and len(whole) == 105
    cut = tmp_path / "bag"
    cut.mkdir()
    (cut / "metadata.yaml").write_bytes((src / "metadata.yaml").read_bytes())
    db3 = src / "test_data_evt3_trigger_0.db3"
    (cut / db3.name).write_bytes(db3.read_bytes()[: db3.stat().st_size // 2])
    got, damage = _raw_messages(cut)
    assert damage is not None and "sqlite3" in str(damage) and "malformed" in str(damage)
    assert 10 < len(got) == damage.messages_read < 105 and got == whole[: len(got)]
    with BagReader(cut) as bag:
        msg = next(bag.messages(raw=False))
    assert msg.data.encoding == "evt3" and msg.data.width == 1280
