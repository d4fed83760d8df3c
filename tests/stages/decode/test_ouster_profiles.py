"""Every lidar packet profile ouster-sdk 1.0 knows: our decode equals ouster-sdk's own pcap packet source +
FrameBatcher, field by field (column times, status, measurement ids and frame ids included), on packets that
ouster-sdk itself encoded (`frame_to_packets`) from metadata with that profile; a field a profile lacks is
absent from the scan file, a dual profile keeps its second return.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ouster.sdk import core
from ouster.sdk.pcap import PcapPacketSource

from stages.decode.api import (
    iter_lidar_scans,
    lidar_fields,
    lidar_returns,
    read_lidar_fields,
    read_lidar_scan,
)
from stages.decode.codecs.ouster import OusterScanDecoder, field_name
from stages.decode.codecs.ouster_pcap import iter_pcap_scans
from stages.decode.params import DecodeParams
from stages.decode.stage import run
from tests.stages.decode.ouster_packets import N_FRAMES, profile_metadata, sdk_frames, sdk_packets, write_pcap

PROFILES = [p for p in core.UDPProfileLidar.__members__ if p not in ("UNKNOWN", "OFF")]


def assert_scans_equal_sdk(scans: list, frames: list[core.LidarFrame]) -> None:
    assert len(frames) >= 1 and len(scans) >= len(frames)
    for scan, frame in zip(scans, frames, strict=False):
        assert scan.frame_id == frame.frame_id
        assert set(scan.fields) == {field_name(f) for f in frame.fields}
        for f in frame.fields:
            ours, theirs = scan.fields[field_name(f)], frame.field(f)
            assert ours.dtype == theirs.dtype and np.array_equal(ours, theirs), f
        assert np.array_equal(scan.t_dev_ns, np.asarray(frame.timestamp, dtype=np.int64))
        assert np.array_equal(scan.status, frame.status)
        assert np.array_equal(scan.measurement_id, frame.measurement_id)
        assert scan.complete == frame.complete()


@pytest.mark.parametrize("profile", PROFILES)
def test_every_profile_equals_ouster_sdk_pcap_source_and_batcher(tmp_path: Path, profile: str) -> None:
    meta = profile_metadata(profile)
    packets = sdk_packets(meta)
    pcap, meta_path = tmp_path / "rec.pcap", tmp_path / "rec.json"
    meta_path.write_text(meta)
    write_pcap(pcap, [(7502, p) for p in packets])
    frames = sdk_frames(pcap, meta_path)
    dec = OusterScanDecoder(meta)
    scans = list(iter_pcap_scans(pcap, dec))
    assert len(frames) >= N_FRAMES - 1  # the batcher may hold the last frame back; we emit it too
    assert len(scans) == N_FRAMES and all(s.complete for s in scans)
    assert_scans_equal_sdk(scans, frames)
    st = dec.stats
    assert (st.lidar_packets, st.malformed_packets, st.dropped_packets) == (len(packets), 0, 0)
    dual = any(f.endswith("2") for f in core.LidarFrame(core.SensorInfo(meta)).fields if f.startswith("RANGE"))
    assert dec.returns == (2 if dual else 1)


@pytest.mark.parametrize(("rows", "cols", "rate_hz", "profile"), [
    (16, 512, 20, "RNG19_RFL8_SIG16_NIR16"), (32, 2048, 10, "RNG19_RFL8_SIG16_NIR16_DUAL"),
    (128, 1024, 10, "RNG15_RFL8_NIR8"), (128, 2048, 10, "LEGACY"), (64, 512, 10, "FUSA_RNG15_RFL8_NIR8_DUAL"),
])
def test_beams_and_columns_equal_ouster_sdk(tmp_path: Path, rows: int, cols: int, rate_hz: int,
                                            profile: str) -> None:
    meta = profile_metadata(profile, rows, cols, rate_hz)
    pcap, meta_path = tmp_path / "rec.pcap", tmp_path / "rec.json"
    meta_path.write_text(meta)
    write_pcap(pcap, [(7502, p) for p in sdk_packets(meta, n_frames=2)])
    scans = list(iter_pcap_scans(pcap, OusterScanDecoder(meta)))
    assert len(scans) == 2 and scans[0].fields[field_name("RANGE")].shape == (rows, cols)
    assert_scans_equal_sdk(scans, sdk_frames(pcap, meta_path))


def test_dual_and_low_bandwidth_through_the_stage_and_read_api(tmp_path: Path) -> None:
    """The stage writes what the profile carries; the read API gives return 1 by default, return 2 on request."""
    for profile, want_fields, returns in [
        ("RNG19_RFL8_SIG16_NIR16_DUAL", {"range_mm", "range2_mm", "signal", "signal2", "reflectivity",
                                         "reflectivity2", "nir", "flags", "flags2"}, 2),
        ("RNG15_RFL8_NIR8", {"range_mm", "reflectivity", "nir", "flags"}, 1),
    ]:
        meta = profile_metadata(profile)
        pcap = tmp_path / f"{profile}.pcap"
        (tmp_path / f"{profile}.json").write_text(meta)
        write_pcap(pcap, [(7502, p) for p in sdk_packets(meta)])
        out = tmp_path / f"out_{profile}"
        assert run(DecodeParams(strict=True), {"bag": pcap, "rig": None, "metadata": None}, out) == 0
        assert set(lidar_fields(out, "lidar")) == want_fields and lidar_returns(out, "lidar") == returns
        frames = sdk_frames(pcap, tmp_path / f"{profile}.json")
        first = read_lidar_scan(out, "lidar", 0)
        assert np.array_equal(first.range_mm, frames[0].field("RANGE")) and first.return_ == 1
        assert set(read_lidar_fields(out, "lidar", 0)) == want_fields | {
            "t_dev_ns", "status", "measurement_id", "frame_id", "complete"}
        if returns == 2:
            second = read_lidar_scan(out, "lidar", 0, return_=2)
            assert np.array_equal(second.range_mm, frames[0].field("RANGE2"))
            assert np.array_equal(second.signal, frames[0].field("SIGNAL2"))
            assert np.array_equal(second.reflectivity, frames[0].field("REFLECTIVITY2"))
            assert np.array_equal(second.nir, frames[0].field("NEAR_IR"))
            assert len(list(iter_lidar_scans(out, "lidar", return_=2))) == N_FRAMES
        else:
            assert first.signal is None
            with pytest.raises(Exception, match="second return"):
                read_lidar_scan(out, "lidar", 0, return_=2)


def test_real_fixtures_equal_ouster_sdk(fixtures_dir: Path, tmp_path: Path) -> None:
    """LEGACY fw 2.0 OS1-64 and OS2-128 single-return pcaps: our frame equals the SDK's (its last frame is
    released by a copy of the packets with the next frame id, since the batcher holds a stream's last frame)."""
    for pcap, meta_path in [
        (fixtures_dir / "ouster_os1_64_legacy_fw20/OS-1-64_1024x10_fw20.pcap",
         fixtures_dir / "ouster_os1_64_legacy_fw20/OS-1-64_sensor_config_reduced.json"),
        (fixtures_dir / "ouster_os2_128_single/OS-2-128-U1_v2.3.0_1024x10.pcap",
         fixtures_dir / "ouster_os2_128_single/OS-2-128-U1_v2.3.0_1024x10.json"),
    ]:
        info = PcapPacketSource(str(pcap), meta=[str(meta_path)]).sensor_info[0]
        pf = core.PacketFormat(info)
        packets = [bytes(np.asarray(p.buf)) for _, p in PcapPacketSource(str(pcap), meta=[str(meta_path)])
                   if isinstance(p, core.LidarPacket)]
        bumped = []
        for buf in packets:
            pkt = core.LidarPacket(pf)
            np.asarray(pkt.buf)[:] = np.frombuffer(buf, np.uint8)
            pf.set_frame_id(pkt, pf.frame_id(np.frombuffer(buf, np.uint8)) + 1)
            bumped.append(bytes(np.asarray(pkt.buf)))
        twice = tmp_path / pcap.name
        twice_meta = tmp_path / meta_path.name
        twice_meta.write_text(meta_path.read_text())
        write_pcap(twice, [(int(info.config.udp_port_lidar or 7502), p) for p in packets + bumped])
        frames = sdk_frames(twice, twice_meta)
        scans = list(iter_pcap_scans(pcap, OusterScanDecoder(meta_path.read_text())))
        assert len(frames) >= 1 and len(scans) == 1
        assert_scans_equal_sdk(scans, frames[:1])
