"""Decode stage on bad input: truncated bag, dropped messages, missing sensors, malformed and unknown messages.

Sync-preset bags (no rendering, ~1 s each) carry the simulator's `truncated_final_chunk` and `dropped_messages`
faults; a small bag written here holds malformed EVT3 and HEVC packets, an undeserialisable message and a topic
of an unknown type.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.bags import BagReader, BagWriter
from pipeline.errors import BagTruncatedError
from pipeline.shards import ShardSet, open_shards
from stages.decode.api import video_path
from stages.decode.codecs.hevc import VideoReader
from stages.decode.params import DecodeParams
from stages.decode.stage import run
from stages.simulate.evt3_encoder import encode_evt3, split_packets, word_times_us
from stages.simulate.messages import MessageFactory
from stages.simulate.video import FFMPEG_ENCODING, HevcEncoder


def _run_stage(bag: Path, out: Path, rig: Path | None = None, metadata: Path | None = None,
               strict: bool = False) -> int:
    """The decode stage's entry point with its default params (`strict` aside)."""
    return run(DecodeParams(strict=strict), {"bag": bag, "rig": rig, "metadata": metadata}, out)


@pytest.fixture(scope="module")
def sync_pair(sync_dropped_run: Path, sync_truncated_run: Path) -> tuple[Path, Path]:
    """The same 20 s sync recording (seed 3, 2 % of IMU/GPS dropped), whole and with its last chunk cut
    (the suite-wide recordings of tests/conftest.py)."""
    return sync_dropped_run, sync_truncated_run


def _decode(sim: Path, out: Path, strict: bool = False) -> tuple[int, ShardSet]:
    rc = _run_stage(sim / "bag", out, sim / "rig", strict=strict)
    return rc, open_shards(out, stage="decode")


def _row_key(row: dict[str, Any]) -> tuple[Any, ...]:
    """A table row as a hashable tuple (list columns, such as covariances, as tuples)."""
    return tuple(tuple(v) if isinstance(v, list) else v for v in row.values())


def test_truncated_bag_decodes_everything_readable(sync_pair: tuple[Path, Path], tmp_path: Path) -> None:
    whole, cut = sync_pair
    rc_whole, full = _decode(whole, tmp_path / "whole")
    rc_cut, part = _decode(cut, tmp_path / "cut")
    assert rc_whole == rc_cut == 0  # not strict: damage is reported, not fatal
    fault = json.loads((cut / "truth" / "faults.json").read_text())["truncated_final_chunk"]
    truncation = part.manifest["qa"]["truncation"]
    assert truncation["offset"] == fault["chunk_start_offset"]
    assert any("truncated" in w for w in part.manifest["warnings"])
    readable: dict[str, list[int]] = {}  # what a plain salvage read of the cut bag delivers
    with pytest.raises(BagTruncatedError), BagReader(cut / "bag") as bag:
        for msg in bag.messages(raw=True):
            readable.setdefault(msg.topic, []).append(msg.log_time_ns)
    assert sum(len(v) for v in readable.values()) == truncation["messages_read"]
    for table, topic in (("imu/imu", "/vectornav/imu"), ("imu/time", "/vectornav/raw/time"),
                         ("gps/fix", "/ublox_gps_node/fix"), ("can/frames", "/from_can_bus"),
                         ("cam0/meta", "/cam_sync/cam0/meta"), ("lidar/time_status", "/ouster_time_status")):
        every = Counter(_row_key(r) for r in full.read_table(table).to_pylist())
        got = Counter(_row_key(r) for r in part.read_table(table).to_pylist())
        assert got.total() == len(readable[topic]) < every.total(), table
        assert not got - every, table  # each readable message decoded exactly as from the whole bag
    for cam in ("event_camera_0", "event_camera_1"):
        assert part.streams[cam]["counts"]["packets"] == len(readable[f"/{cam}/events"])


def test_strict_fails_only_on_damage(sync_pair: tuple[Path, Path], tmp_path: Path, fixtures_dir: Path) -> None:
    _, cut = sync_pair
    rc, shards = _decode(cut, tmp_path / "strict", strict=True)
    assert rc == 1 and shards.manifest["qa"]["input_damage"]  # output is still written, complete
    clean = fixtures_dir / "evt3_ros2_db3_hd_trigger"
    assert _run_stage(clean, tmp_path / "clean", strict=True) == 0


def test_dropped_messages_are_gaps(sync_pair: tuple[Path, Path], tmp_path: Path) -> None:
    whole, _ = sync_pair
    _, shards = _decode(whole, tmp_path / "whole")
    for topic, truth_name, stream in (("/vectornav/imu", "imu", "imu"), ("/ublox_gps_node/fix", "gps", "gps")):
        t = pq.read_table(whole / "truth" / truth_name).sort_by("t_ns")
        recorded = np.asarray(t["recorded"])
        kept = np.flatnonzero(recorded)
        interior = int((~recorded[kept[0]:kept[-1]]).sum())
        gaps = shards.streams[stream]["info"]["topics"][topic]["gaps"]
        assert interior > 0 and gaps["missing"] == interior, topic
        assert gaps["backward_steps"] == 0
        assert any(f"{topic} has" in w for w in shards.manifest["warnings"])
    assert shards.streams["imu"]["info"]["topics"]["/vectornav/raw/time"]["gaps"]["missing"] == 0


def test_rig_sensors_missing_from_the_bag_are_warnings(sync_pair: tuple[Path, Path], tmp_path: Path) -> None:
    whole, _ = sync_pair
    rc, shards = _decode(whole, tmp_path / "whole")  # the sync preset records neither video nor LiDAR packets
    assert rc == 0
    missing = shards.manifest["qa"]["missing_rig_topics"]
    assert sorted(missing) == ["/cam_sync/cam0/image_raw/ffmpeg", "/cam_sync/cam1/image_raw/ffmpeg",
                               "/lidar_packets"]
    for topic in missing:
        assert any(topic in w for w in shards.manifest["warnings"])
    # the cameras' meta is written on its own, under the camera's name
    assert shards.read_table("cam0/meta").num_rows == pq.read_table(whole / "truth" / "cam0" / "frames").num_rows
    assert shards.streams["lidar"]["info"]["type"] == "ouster_lidar"
    assert shards.read_table("lidar/time_status").num_rows > 0


def _malformed_bag(path: Path) -> dict[str, list[int]]:
    """A bag with bad packets on purpose; returns the indices of the bad messages per topic."""
    rng = np.random.default_rng(7)
    t = np.sort(rng.integers(1_000_000, 1_200_000, 5000))
    x, y = rng.integers(0, 64, 5000).astype(np.uint16), rng.integers(0, 48, 5000).astype(np.uint16)
    p = rng.integers(0, 2, 5000).astype(np.uint8)
    empty = np.empty(0, np.int64)
    words = encode_evt3(t, x, y, p, empty, empty.astype(np.uint8), empty.astype(np.uint8))
    packets = split_packets(words, word_times_us(words), 10_000)
    enc = HevcEncoder(64, 48, gop=5)
    video = [pkt for i in range(20) for pkt in enc.encode(np.full((48, 64), 10 * i, np.uint8))] + enc.flush()
    bad = {"/cam/events": [3], "/cam/image_raw/ffmpeg": [7], "/imu": [2]}
    with BagWriter(path) as bag:
        msgs = MessageFactory(bag.typestore)
        for topic, msgtype in (("/cam/events", "event_camera_msgs/msg/EventPacket"),
                               ("/cam/image_raw/ffmpeg", "ffmpeg_image_transport_msgs/msg/FFMPEGPacket"),
                               ("/imu", "sensor_msgs/msg/Imu"), ("/chatter", "std_msgs/msg/String"),
                               ("/os/lidar_packets", "ouster_sensor_msgs/msg/PacketMsg")):
            bag.add_topic(topic, msgtype)
        t_ns = 1_000_000_000
        for i, pk in enumerate(packets):
            data = pk.view(np.uint8)[:-1] if i in bad["/cam/events"] else pk
            bag.write("/cam/events", t_ns + i * 10_000_000, bag.new(
                "event_camera_msgs/msg/EventPacket", header=msgs.header(t_ns + i * 10_000_000, "cam"), height=48,
                width=64, seq=i, time_base=0, encoding="evt3", is_bigendian=False, events=data.view(np.uint8)))
        for i, pkt in enumerate(video):
            data = b"\x00\x00\x01\xff\xff" + bytes(20) if i in bad["/cam/image_raw/ffmpeg"] else pkt.data
            bag.write("/cam/image_raw/ffmpeg", t_ns + i * 10_000_000 + 1, msgs.ffmpeg_packet(
                msgs.header(t_ns + i * 10_000_000, "cam"), 64, 48, FFMPEG_ENCODING, pkt.pts, pkt.is_keyframe, data))
        for i in range(5):
            stamp = t_ns + i * 2_500_000
            imu = msgs.imu(msgs.header(stamp, "imu"), np.zeros(3), np.array([0.0, 0.0, 9.81]))
            raw = bag.typestore.serialize_cdr(imu, "sensor_msgs/msg/Imu")
            bag.write_raw("/imu", stamp + 2, raw[:40] if i in bad["/imu"] else raw)
        bag.write("/chatter", t_ns, bag.new("std_msgs/msg/String", data="hello"))
        for i in range(2):  # no metadata anywhere: counted, not decoded
            bag.write("/os/lidar_packets", t_ns + i, bag.new("ouster_sensor_msgs/msg/PacketMsg",
                                                             buf=np.zeros(24832, np.uint8)))
    return {"n_event_packets": [len(packets)], "n_video": [len(video)], **bad}


def test_malformed_messages_are_counted_with_topic_and_index(tmp_path: Path) -> None:
    bad = _malformed_bag(tmp_path / "bag")
    assert _run_stage(tmp_path / "bag", tmp_path / "out") == 0
    shards = open_shards(tmp_path / "out", stage="decode")
    events = shards.streams["cam.events"]
    skipped = events["info"]["topics"]["/cam/events"]["skipped"]
    assert skipped["malformed"]["indices"] == bad["/cam/events"]
    status = shards.read_table("cam.events/packets")["status"].to_pylist()
    assert [i for i, s in enumerate(status) if s] == bad["/cam/events"]
    assert events["counts"]["cd_events"] + events["counts"]["quarantined_cd_events"] < 5000  # a packet is gone
    video = shards.streams["cam.image_raw.ffmpeg"]
    reasons = video["info"]["topics"]["/cam/image_raw/ffmpeg"]["skipped"]
    assert reasons["malformed"]["indices"] == bad["/cam/image_raw/ffmpeg"]
    assert reasons["after_malformed_packet"]["indices"] == [8, 9]  # until the next keyframe (gop 5)
    n_frames = bad["n_video"][0] - 3
    assert video["counts"]["frames"] == n_frames == shards.read_table("cam.image_raw.ffmpeg/frames").num_rows
    with VideoReader(video_path(shards, "cam.image_raw.ffmpeg")) as reader:
        assert sum(1 for _ in reader.frames()) == n_frames
    imu = shards.streams["imu"]
    assert imu["info"]["topics"]["/imu"]["skipped"]["undecodable"]["indices"] == bad["/imu"]
    assert imu["counts"]["imu_rows"] == 4
    assert shards.manifest["qa"]["unknown_topics"] == {"/chatter": {"msgtype": "std_msgs/msg/String",
                                                                    "messages": 1}}
    lidar = shards.streams["os.lidar_packets"]
    assert lidar["info"]["topics"]["/os/lidar_packets"]["skipped"]["no_metadata"]["count"] == 2
    assert "metadata" in lidar["info"]["not_decoded"] and lidar["info"]["type"] == "ouster_lidar"
    damage = shards.manifest["qa"]["input_damage"]
    assert any("LiDAR packets not decoded" in line for line in damage)
    for topic in ("/cam/events", "/cam/image_raw/ffmpeg", "/imu", "/os/lidar_packets"):
        assert any(topic in line and "skipped" in line for line in damage), topic
