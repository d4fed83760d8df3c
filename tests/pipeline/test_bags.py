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
