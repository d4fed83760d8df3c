"""Ouster packets in ROS 1 and ROS 2 bags (`ouster_ros/PacketMsg` and `ouster_sensor_msgs/msg/PacketMsg`, lidar and
IMU packet topics): the sensor metadata from the bag's metadata topic when there is one, else `--metadata`, else a
named error; scans equal ouster-sdk's own packet source + FrameBatcher on the same packets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from pipeline.shards import open_shards
from stages.decode.api import iter_lidar_scans, lidar_fields, lidar_imu, lidar_returns
from stages.decode.params import DecodeParams
from stages.decode.stage import run
from tests.stages.decode.ouster_packets import N_FRAMES, profile_metadata, sdk_frames, sdk_packets, write_pcap
from tests.stages.decode.test_ouster_profiles import assert_scans_equal_sdk

PROFILE = "RNG19_RFL8_SIG16_NIR16_DUAL"


def imu_payloads(n: int) -> list[bytes]:
    """LEGACY IMU packets (48 B): sys/accel/gyro timestamps u64, then 6 float32."""
    out = []
    for k in range(n):
        ts = np.array([10**9 + k * 10**7] * 3, dtype="<u8").tobytes()
        out.append(ts + np.array([0.0, 0.0, 1.0, 0.5, -0.5, 0.25], dtype="<f4").tobytes())
    return out


def write_ouster_bag(path: Path, kind: str, metadata: str | None, packets: list[bytes], imu: list[bytes],
                     ns: str = "/ouster") -> None:
    """A ROS 1 `.bag` (ouster_ros/PacketMsg), or a rosbag2 sqlite3 directory (ouster_sensor_msgs/msg/PacketMsg)."""
    store = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
    msgtype = "ouster_ros/msg/PacketMsg" if kind == "ros1" else "ouster_sensor_msgs/msg/PacketMsg"
    store.register(get_types_from_msg("uint8[] buf", msgtype))
    packet_cls, string_cls = store.types[msgtype], store.types["std_msgs/msg/String"]
    writer = Ros1Writer(path) if kind == "ros1" else Ros2Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3)
    ser = store.serialize_ros1 if kind == "ros1" else store.serialize_cdr
    writer.open()
    try:
        lidar = writer.add_connection(f"{ns}/lidar_packets", msgtype, typestore=store)
        imu_conn = writer.add_connection(f"{ns}/imu_packets", msgtype, typestore=store)
        t = 1_700_000_000 * 10**9
        if metadata is not None:
            meta = writer.add_connection(f"{ns}/metadata", "std_msgs/msg/String", typestore=store)
            writer.write(meta, t, ser(string_cls(data=metadata), "std_msgs/msg/String"))
        for k, p in enumerate(packets):
            writer.write(lidar, t + 1000 + k * 1_562_500, ser(packet_cls(buf=np.frombuffer(p, np.uint8)), msgtype))
            if k % 16 == 0 and k // 16 < len(imu):
                writer.write(imu_conn, t + 2000 + k * 1_562_500,
                             ser(packet_cls(buf=np.frombuffer(imu[k // 16], np.uint8)), msgtype))
    finally:
        writer.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, list[bytes], list]:
    """Dual-return packets made by ouster-sdk and the frames its pcap source + batcher make of them."""
    tmp = tmp_path_factory.mktemp("ref")
    meta = profile_metadata(PROFILE)
    packets = sdk_packets(meta)
    write_pcap(tmp / "ref.pcap", [(7502, p) for p in packets])
    (tmp / "ref.json").write_text(meta)
    return meta, packets, sdk_frames(tmp / "ref.pcap", tmp / "ref.json")


@pytest.mark.parametrize("kind", ["ros1", "ros2_db3"])
def test_bag_with_metadata_topic_equals_ouster_sdk(tmp_path: Path, reference, kind: str) -> None:
    meta, packets, frames = reference
    bag = tmp_path / ("rec.bag" if kind == "ros1" else "rec")
    imu = imu_payloads(4)
    write_ouster_bag(bag, kind, meta, packets, imu)
    out = tmp_path / "out"
    assert run(DecodeParams(strict=True), {"bag": bag, "rig": None, "metadata": None}, out) == 0
    shards = open_shards(out, stage="decode")
    assert "/ouster/lidar_packets" not in shards.manifest["qa"]["unknown_topics"]
    assert set(shards.streams) >= {"ouster.lidar_packets"}
    info = shards.streams["ouster.lidar_packets"]["info"]
    assert info["metadata_source"] == "bag topic /ouster/metadata"
    assert set(info["topics"]) == {"/ouster/lidar_packets", "/ouster/imu_packets"}
    assert lidar_returns(out, "ouster.lidar_packets") == 2 and "range2_mm" in lidar_fields(out, "ouster.lidar_packets")

    class Scan:  # the read API's scan, in the shape assert_scans_equal_sdk compares
        def __init__(self, s) -> None:
            self.frame_id, self.fields, self.t_dev_ns = s.frame_id, s.fields, s.t_dev_ns
            self.status, self.measurement_id, self.complete = s.status, s.measurement_id, s.complete

    scans = [Scan(s) for s in iter_lidar_scans(out, "ouster.lidar_packets")]
    assert len(scans) == N_FRAMES
    assert_scans_equal_sdk(scans, frames)
    table = lidar_imu(out, "ouster.lidar_packets")
    assert table is not None and table.num_rows == len(imu)


def test_bag_without_metadata_topic_uses_metadata_option_else_names_the_fix(tmp_path: Path, reference) -> None:
    meta, packets, _ = reference
    bag = tmp_path / "rec.bag"
    write_ouster_bag(bag, "ros1", None, packets, [])
    rc = run(DecodeParams(strict=True), {"bag": bag, "rig": None, "metadata": None}, tmp_path / "none")
    damage = open_shards(tmp_path / "none", stage="decode").manifest["qa"]["input_damage"]
    assert rc == 1 and any("no Ouster metadata JSON" in line and "--metadata" in line for line in damage)
    meta_path = tmp_path / "sensor.json"
    meta_path.write_text(meta)
    out = tmp_path / "out"
    assert run(DecodeParams(strict=True), {"bag": bag, "rig": None, "metadata": meta_path}, out) == 0
    assert open_shards(out, stage="decode").streams["ouster.lidar_packets"]["info"]["metadata_source"] == str(
        meta_path)
    assert sum(1 for _ in iter_lidar_scans(out, "ouster.lidar_packets")) == N_FRAMES
