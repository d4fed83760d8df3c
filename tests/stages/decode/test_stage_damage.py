"""Damage is recorded, never silent: cut / empty pcaps, wrong metadata, mismatching ids, a bag with nothing to
decode; each is a manifest `input_damage` entry with counts, exit 1 under `strict`, and an empty file says so."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.bags import BagWriter
from pipeline.shards import open_shards
from stages.decode.api import lidar_scan_count
from stages.decode.params import DecodeParams
from stages.decode.stage import run
from tests.stages.decode.ouster_packets import profile_metadata, sdk_packets, write_pcap


def decode(bag: Path, out: Path, metadata: Path | None = None, **params) -> tuple[int, dict]:
    rc = run(DecodeParams(strict=True, **params), {"bag": bag, "rig": None, "metadata": metadata}, out)
    return rc, open_shards(out, stage="decode").manifest


def pcap_with(tmp_path: Path, profile: str = "RNG19_RFL8_SIG16_NIR16", n_frames: int = 2,
              name: str = "rec") -> tuple[Path, str, list[bytes]]:
    meta = profile_metadata(profile)
    packets = sdk_packets(meta, n_frames)
    pcap = tmp_path / f"{name}.pcap"
    (tmp_path / f"{name}.json").write_text(meta)
    write_pcap(pcap, [(7502, p) for p in packets])
    return pcap, meta, packets


def test_empty_pcap_says_empty_and_fails_strict(tmp_path: Path) -> None:
    pcap = tmp_path / "rec.pcap"
    pcap.write_bytes(b"")
    (tmp_path / "rec.json").write_text(profile_metadata("RNG19_RFL8_SIG16_NIR16"))
    rc, manifest = decode(pcap, tmp_path / "out")
    damage = manifest["qa"]["input_damage"]
    assert rc == 1 and any("empty" in line for line in damage)
    assert not any("truncated" in line for line in damage)
    assert manifest["qa"]["pcap"]["empty"] and manifest["streams"]["lidar"]["counts"]["packets"] == 0
    assert run(DecodeParams(), {"bag": pcap, "rig": None, "metadata": None}, tmp_path / "lenient") == 0


def test_header_only_pcap_has_no_records(tmp_path: Path) -> None:
    pcap, _, _ = pcap_with(tmp_path)
    pcap.write_bytes(pcap.read_bytes()[:24])
    rc, manifest = decode(pcap, tmp_path / "out")
    assert rc == 1 and any("no packet records" in line for line in manifest["qa"]["input_damage"])


def test_pcap_cut_inside_a_record_keeps_what_is_readable(tmp_path: Path) -> None:
    pcap, _, packets = pcap_with(tmp_path, n_frames=2)
    data = pcap.read_bytes()
    pcap.write_bytes(data[:-5000])  # inside the last record
    rc, manifest = decode(pcap, tmp_path / "out")
    damage = manifest["qa"]["input_damage"]
    line = next(line for line in damage if "truncated inside record" in line)
    assert f"record {len(packets) - 1}" in line and f"{len(packets) - 1} complete records" in line
    assert manifest["qa"]["pcap"]["cut_record"] == len(packets) - 1
    assert rc == 1 and lidar_scan_count(tmp_path / "out", "lidar") == 2  # the 2nd scan lacks one packet
    assert manifest["streams"]["lidar"]["counts"]["lidar_packets"] == len(packets) - 1


def test_legacy_pcap_with_full_metadata_decodes(tmp_path: Path) -> None:
    """LEGACY packets carry no init_id / serial: full metadata (with both) must not make every packet skipped."""
    pcap, meta, _ = pcap_with(tmp_path, "LEGACY", n_frames=2)
    assert json.loads(meta)["sensor_info"]["initialization_id"] != 0
    rc, manifest = decode(pcap, tmp_path / "out")
    assert rc == 0 and manifest["qa"]["input_damage"] == []
    assert manifest["streams"]["lidar"]["counts"]["complete_scans"] == 2
    assert manifest["streams"]["lidar"]["info"]["udp_profile_lidar"] == "LEGACY"


def test_metadata_of_another_profile_is_damage_with_counts(tmp_path: Path) -> None:
    pcap, _, packets = pcap_with(tmp_path, "LEGACY")
    wrong = tmp_path / "wrong.json"
    wrong.write_text(profile_metadata("RNG19_RFL8_SIG16_NIR16"))
    rc, manifest = decode(pcap, tmp_path / "out", metadata=wrong)
    damage = manifest["qa"]["input_damage"]
    assert rc == 1 and any(f"{len(packets)} packet(s) but no LiDAR scan decoded" in line for line in damage)
    assert any(f"{len(packets)} message(s)" in line and "malformed" in line for line in damage)


@pytest.mark.parametrize("what", ["init_id", "serial"])
def test_packets_of_another_sensor_session_are_damage(tmp_path: Path, what: str) -> None:
    pcap, meta, packets = pcap_with(tmp_path)
    doc = json.loads(meta)
    key = "initialization_id" if what == "init_id" else "prod_sn"
    doc["sensor_info"][key] = 1234 if what == "init_id" else "992210000957"
    other = tmp_path / "other.json"
    other.write_text(json.dumps(doc))
    rc, manifest = decode(pcap, tmp_path / "out", metadata=other)
    damage = manifest["qa"]["input_damage"]
    assert rc == 1 and any("no LiDAR scan decoded" in line for line in damage)
    assert any(f"{len(packets)} LiDAR packet(s) with" in line and "skipped" in line for line in damage)
    rc, manifest = decode(pcap, tmp_path / "soft", metadata=other, ouster_soft_id_check=True)
    assert manifest["streams"]["lidar"]["counts"]["scans"] == 2
    assert any("decoded anyway" in line for line in manifest["qa"]["input_damage"]) and rc == 1


def test_bag_without_a_decodable_stream_is_damage(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    with BagWriter(bag) as w:
        w.add_topic("/chatter", "std_msgs/msg/String")
        w.write("/chatter", 1, w.new("std_msgs/msg/String", data="hi"))
    rc, manifest = decode(bag, tmp_path / "out")
    assert rc == 1 and any("no decodable stream" in line and "/chatter" in line
                           for line in manifest["qa"]["input_damage"])
    assert any("/chatter (std_msgs/msg/String, 1 messages)" in w for w in manifest["warnings"])


def test_event_packets_of_other_encodings_are_counted_per_topic_and_encoding(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    with BagWriter(bag) as w:
        for topic in ("/a/events", "/b/events"):
            w.add_topic(topic, "event_camera_msgs/msg/EventPacket")
        stamp = w.new("builtin_interfaces/msg/Time", sec=1, nanosec=0)
        header = w.new("std_msgs/msg/Header", stamp=stamp, frame_id="x")
        for seq in range(6):
            for topic, enc in (("/a/events", "evt2"), ("/b/events", "libcaer_cmp" if seq % 2 else "evt2")):
                w.write(topic, 10 + seq, w.new("event_camera_msgs/msg/EventPacket", header=header, height=480,
                                               width=640, seq=seq, time_base=0, encoding=enc, is_bigendian=False,
                                               events=np.zeros(8, np.uint8)))
    rc, manifest = decode(bag, tmp_path / "out")
    damage = manifest["qa"]["input_damage"]
    assert rc == 1
    assert any("6 message(s) of /a/events skipped (unsupported encoding evt2)" in line for line in damage)
    assert any("3 message(s) of /b/events skipped (unsupported encoding libcaer_cmp)" in line for line in damage)
    assert any("3 message(s) of /b/events skipped (unsupported encoding evt2)" in line for line in damage)
    skipped = manifest["streams"]["b.events"]["info"]["topics"]["/b/events"]["skipped"]
    assert skipped["unsupported encoding libcaer_cmp"]["indices"] == [1, 3, 5]


def test_empty_bag_is_damage_that_says_empty(tmp_path: Path) -> None:
    bag = tmp_path / "x.mcap"
    bag.write_bytes(b"")
    rc, manifest = decode(bag, tmp_path / "out")
    damage = manifest["qa"]["input_damage"]
    assert rc == 1 and len(damage) == 1 and "empty" in damage[0] and "truncated" not in damage[0]
