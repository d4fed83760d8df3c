"""Decode stage on the real recordings in ../shared/fixtures (EVT3 db3 bag, Ouster pcaps, ROS 1 bag, Mazda DBC).

The HEVC bear clip goes through the same remux/reader path in tests/stages/decode/test_video.py.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.bags import BagReader, BagWriter
from pipeline.shards import ShardSet, open_shards
from stages.decode.codecs.ouster_pcap import read_pcap_packets
from stages.decode.params import DecodeParams
from stages.decode.stage import run

OS1 = "ouster_os1_64_legacy_fw20/OS-1-64_1024x10_fw20.pcap"
OS2 = "ouster_os2_128_single/OS-2-128-U1_v2.3.0_1024x10.pcap"


def _decode(src: Path, out: Path, rig: Path | None = None, metadata: Path | None = None) -> ShardSet:
    assert run(DecodeParams(), {"bag": src, "rig": rig, "metadata": metadata}, out) == 0
    return open_shards(out, stage="decode")


def test_evt3_db3_bag_matches_reference_sums(fixtures_dir: Path, tmp_path: Path) -> None:
    shards = _decode(fixtures_dir / "evt3_ros2_db3_hd_trigger", tmp_path / "out")
    stream = "event_camera.events"  # no rig: named after the topic /event_camera/events
    info = shards.streams[stream]["info"]
    assert info["type"] == "event_camera" and info["sensor_size_px"] == [1280, 720]
    cd = shards.read_table(f"{stream}/cd")
    assert cd.num_rows == 82_469 and shards.streams[stream]["counts"]["quarantined_cd_events"] == 0
    t_us = cd["t_us"].to_numpy()
    # PROVENANCE.md: sensor time in ns = time_base (0) + t_us * 1000
    assert int(t_us.sum()) * 1000 == 1_222_326_831_810_000 and np.all(np.diff(t_us) >= 0)
    assert int(cd["x"].to_numpy().astype(np.int64).sum()) == 42_078_718
    assert int(cd["y"].to_numpy().astype(np.int64).sum()) == 31_656_267
    assert int(cd["p"].to_numpy().astype(np.int64).sum()) == 41_439
    trig = shards.read_table(f"{stream}/trigger").to_pydict()
    assert sum(trig["t_us"]) * 1000 == 29_096_982_000 and sum(trig["edge"]) == 1 and sum(trig["id"]) == 0
    packets = shards.read_table(f"{stream}/packets").to_pydict()
    assert len(packets["seq"]) == 105 and all(s == 0 for s in packets["status"])


@pytest.mark.parametrize(("pcap", "metadata", "rows", "nonzero", "max_mm", "imu"), [
    (OS1, "ouster_os1_64_legacy_fw20/OS-1-64_sensor_config_reduced.json", 64, 16_749, 78_859, 11),
    (OS2, None, 128, 119_682, 331_606, 10),  # metadata: the .json with the pcap's stem
])
def test_ouster_pcaps_decode_to_complete_frames(fixtures_dir: Path, tmp_path: Path, pcap: str, metadata: str | None,
                                                rows: int, nonzero: int, max_mm: int, imu: int) -> None:
    json_path = fixtures_dir / metadata if metadata else None
    shards = _decode(fixtures_dir / pcap, tmp_path / "out", metadata=json_path)
    index = shards.read_table("lidar/index").to_pylist()
    assert len(index) == 1 and index[0]["complete"] and index[0]["n_valid_columns"] == 1024
    assert index[0]["n_missing_packets"] == 0 and index[0]["n_packets"] == 64
    scan = shards.npz("lidar/scans", "scan_000000")
    assert scan["range_mm"].shape == (rows, 1024) and scan["range_mm"].dtype == np.uint32
    assert int((scan["range_mm"] > 0).sum()) == nonzero and int(scan["range_mm"].max()) == max_mm
    assert np.all(np.diff(scan["t_dev_ns"]) > 0)
    assert 99e6 < index[0]["last_t_dev_ns"] - index[0]["first_t_dev_ns"] < 100e6  # one 10 Hz frame
    assert shards.read_table("lidar/imu").num_rows == imu
    info = shards.streams["lidar"]["info"]
    assert info["decoder"]["complete_scans"] == 1 and info["pixels_per_column"] == rows
    assert info["metadata_source"] == str(json_path or (fixtures_dir / pcap).with_suffix(".json"))


def test_pcap_decode_is_byte_identical_twice(fixtures_dir: Path, tmp_path: Path) -> None:
    def digest(d: Path) -> dict[str, str]:
        return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*"))
                if p.is_file()}

    _decode(fixtures_dir / OS2, tmp_path / "a")
    _decode(fixtures_dir / OS2, tmp_path / "b")
    assert digest(tmp_path / "a") == digest(tmp_path / "b")


def test_ouster_packets_from_a_bag_with_a_malformed_one(fixtures_dir: Path, tmp_path: Path) -> None:
    """PacketMsg messages with the metadata on the bag's own String topic (as ouster-ros records it)."""
    pcap = fixtures_dir / OS2
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/os/lidar_packets", "ouster_sensor_msgs/msg/PacketMsg")
        bag.add_topic("/os/metadata", "std_msgs/msg/String")
        bag.write("/os/metadata", 1, bag.new("std_msgs/msg/String", data=pcap.with_suffix(".json").read_text()))
        for i, (t_ns, _, payload) in enumerate(read_pcap_packets(pcap, 7502)):
            if i == 10:
                bag.write("/os/lidar_packets", t_ns - 1, bag.new("ouster_sensor_msgs/msg/PacketMsg",
                                                                 buf=np.zeros(100, np.uint8)))
            bag.write("/os/lidar_packets", t_ns, bag.new("ouster_sensor_msgs/msg/PacketMsg",
                                                         buf=np.frombuffer(payload, np.uint8)))
    shards = _decode(tmp_path / "bag", tmp_path / "out")
    stream = shards.streams["os.lidar_packets"]
    assert stream["info"]["metadata_source"] == "bag topic /os/metadata"
    assert stream["counts"]["scans"] == 1 and stream["counts"]["complete_scans"] == 1
    skipped = stream["info"]["topics"]["/os/lidar_packets"]["skipped"]
    assert skipped["malformed"]["indices"] == [10] and stream["counts"]["malformed_packets"] == 1
    reference = _decode(pcap, tmp_path / "ref").npz("lidar/scans", "scan_000000")["range_mm"]
    assert np.array_equal(shards.npz("os.lidar_packets/scans", "scan_000000")["range_mm"], reference)


def test_ros1_bag_imu_fix_odometry(fixtures_dir: Path, tmp_path: Path) -> None:
    shards = _decode(fixtures_dir / "ros1_bag_husky_imu_navsat_odom" / "test1.bag", tmp_path / "out")
    assert shards.read_table("imu.data/imu").num_rows == 11_865
    fix = shards.read_table("fix/fix").to_pydict()
    assert len(fix["latitude_deg"]) == 989
    assert fix["latitude_deg"][0] == pytest.approx(42.375812, abs=1e-6)
    assert fix["longitude_deg"][0] == pytest.approx(-71.147395, abs=1e-6)
    assert fix["altitude_m"][0] == pytest.approx(7.3, abs=0.05) and fix["status"][0] == 1
    odom = shards.read_table("husky_velocity_controller.odom/odometry").to_pydict()
    assert len(odom["header_stamp_ns"]) == 3_952
    assert set(odom["frame_id"]) == {"odom"} and set(odom["child_frame_id"]) == {"base_link"}
    imu = shards.read_table("imu.data/imu").to_pydict()
    gravity = np.linalg.norm([np.mean(imu[f"accel_{a}_mps2"]) for a in "xyz"])
    assert 9.3 < gravity < 10.0  # PROVENANCE.md: ~9.6 m/s^2 (on +y)
    assert shards.streams["imu.data"]["info"]["type"] == "imu"
    assert shards.streams["fix"]["info"]["rate_hz"] == pytest.approx(2.5, rel=0.05)
    with BagReader(fixtures_dir / "ros1_bag_husky_imu_navsat_odom" / "test1.bag") as bag:
        first = next(bag.messages(["/imu/data"], raw=False))
        assert imu["log_time_ns"][0] == first.log_time_ns
        # covariances kept whole, message by message (the bag's definitions, deserialised by rosbags)
        sent = {t: [m.data for m in bag.messages([t], raw=False)]
                for t in ("/imu/data", "/fix", "/husky_velocity_controller/odom")}
    expect = {
        ("imu", "orientation_covariance_rad2"): [m.orientation_covariance for m in sent["/imu/data"]],
        ("imu", "gyro_covariance_rad2ps2"): [m.angular_velocity_covariance for m in sent["/imu/data"]],
        ("imu", "accel_covariance_m2ps4"): [m.linear_acceleration_covariance for m in sent["/imu/data"]],
        ("fix", "position_covariance_m2"): [m.position_covariance for m in sent["/fix"]],
        ("odom", "pose_covariance"): [m.pose.covariance for m in sent["/husky_velocity_controller/odom"]],
        ("odom", "twist_covariance"): [m.twist.covariance for m in sent["/husky_velocity_controller/odom"]],
    }
    tables = {"imu": imu, "fix": fix, "odom": odom}
    for (table, column), matrices in expect.items():
        assert np.array_equal(np.asarray(tables[table][column]), np.asarray(matrices)), column
    assert np.asarray(expect["fix", "position_covariance_m2"]).any()  # the fixture's are not all zero
    assert np.asarray(expect["imu", "gyro_covariance_rad2ps2"]).any()


def test_mazda_dbc_decodes_with_warnings(fixtures_dir: Path, tmp_path: Path, sync_dropped_run: Path) -> None:
    sim = sync_dropped_run
    rig = tmp_path / "rig"
    shutil.copytree(sim / "rig", rig)
    shutil.copyfile(fixtures_dir / "opendbc_mazda_2017" / "mazda_2017.dbc", rig / "mazda_2017.dbc")
    spec = yaml.safe_load((rig / "rig.yaml").read_text())
    spec["sensors"]["can"]["dbc"] = "mazda_2017.dbc"
    (rig / "rig.yaml").write_text(yaml.safe_dump(spec))
    ours = _decode(sim / "bag", tmp_path / "sim_dbc", sim / "rig")
    mazda = _decode(sim / "bag", tmp_path / "mazda_dbc", rig)
    info = mazda.streams["can"]["info"]
    assert info["dbc"]["file"] == "mazda_2017.dbc" and info["dbc"]["signals"] > 500
    warnings = info["dbc"]["warnings"]
    assert any("2017_1" in w for w in warnings) and any("5_SEC_DISABLE_TIMER" in w for w in warnings)
    assert any("terminat" in w for w in warnings)
    signals = mazda.read_table("can/signals")
    assert {"ENGINE_DATA.SPEED", "STEER.STEER_ANGLE", "STEER.CHKSUM_MAYBE"} <= set(signals.column_names)
    assert any(c.endswith("._5_SEC_DISABLE_TIMER") for c in signals.column_names)  # renamed on load
    # WHEEL_SPEEDS has the same layout in both DBCs: the same physical values
    a = ours.read_table("can/signals").to_pydict()
    b = signals.to_pydict()
    assert np.allclose(np.asarray(a["WHEEL_SPEEDS.FL"]), np.asarray(b["WHEEL_SPEEDS.FL"]), equal_nan=True)
    assert np.isfinite(np.asarray(b["WHEEL_SPEEDS.FL"])).sum() == info["decode"]["frames_per_id"]["533"]
