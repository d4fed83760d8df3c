"""Our pcap reader against ouster-sdk's `PcapPacketSource`: the same lidar/IMU datagrams, byte for byte, on both
real fixtures and on fragmented captures where a stale fragment with the same IPv4 id comes first (the case our
reassembly used to drop); one case (a stale *last* fragment of a shorter datagram) ours recovers and the SDK's
loses. Ours also reports what it could not read (`PcapReadReport`), which the SDK's source does not."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from ouster.sdk import core
from ouster.sdk.pcap import PcapPacketSource

from stages.decode.codecs.ouster_pcap import PcapReadReport, read_pcap_packets

OS2 = "ouster_os2_128_single/OS-2-128-U1_v2.3.0_1024x10"
OS1_LEGACY = ("ouster_os1_64_legacy_fw20/OS-1-64_1024x10_fw20.pcap",
              "ouster_os1_64_legacy_fw20/OS-1-64_sensor_config_reduced.json")


def sdk_datagrams(pcap: Path, meta: Path) -> list[bytes]:
    src = PcapPacketSource(str(pcap), meta=[str(meta)])
    out = [bytes(np.asarray(p.buf)) for _, p in src]
    src.close()
    return out


@pytest.mark.parametrize("name", ["os2", "legacy"])
def test_fixture_datagrams_equal_ouster_sdk_source(fixtures_dir: Path, name: str) -> None:
    if name == "os2":
        pcap, meta = fixtures_dir / f"{OS2}.pcap", fixtures_dir / f"{OS2}.json"
    else:
        pcap, meta = fixtures_dir / OS1_LEGACY[0], fixtures_dir / OS1_LEGACY[1]
    theirs = sdk_datagrams(pcap, meta)
    rep = PcapReadReport()
    ours = [p for _, _, p in read_pcap_packets(pcap, report=rep)]
    assert ours == theirs and len(ours) in (74, 75)
    assert rep.damage() == [] and rep.records == len(ours)


def _fragments(t_ns: int, ident: int, payload: bytes, only: set[int] | None = None, mtu: int = 1500) -> list[bytes]:
    udp = struct.pack(">HHHH", 7502, 7502, 8 + len(payload), 0) + payload
    step, out = (mtu - 20) // 8 * 8, []
    for off in range(0, len(udp), step):
        chunk = udp[off:off + step]
        if only is not None and off not in only:
            continue
        more = off + len(chunk) < len(udp)
        ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(chunk), ident, (0x2000 if more else 0) | off // 8, 64,
                         17, 0, bytes([10, 5, 5, 1]), bytes([10, 5, 5, 2])) + chunk
        eth = b"\xff" * 6 + b"\x02" * 6 + b"\x08\x00" + ip
        out.append(struct.pack(">IIII", t_ns // 10**9, t_ns % 10**9, len(eth), len(eth)) + eth)
    return out


def _stale_capture(path: Path, lidar: list[bytes], stale: str) -> None:
    """Every packet fragmented at MTU 1500 (IPv4 id = packet number); before packet 10, a lone fragment of an
    earlier datagram with id 10: `mid` a middle fragment 1 ms before, `old` the same 5 s before, `last` the
    final fragment of a shorter (5000 B) datagram 1 ms before."""
    records = [struct.pack(">IHHiIII", 0xA1B23C4D, 2, 4, 0, 0, 65535, 1)]
    t = 10**18
    for k, payload in enumerate(lidar):
        t += 1_562_500
        if k == 10:
            junk = bytes(len(payload))
            if stale == "mid":
                records += _fragments(t - 10**6, 10, junk, only={1480})
            elif stale == "old":
                records += _fragments(t - 5 * 10**9, 10, junk, only={1480})
            else:
                records += _fragments(t - 10**6, 10, junk[:5000], only={4440})
        records += _fragments(t, k, payload)
    path.write_bytes(b"".join(records))


@pytest.mark.parametrize("stale", ["mid", "old", "last"])
def test_stale_fragment_with_the_same_id_does_not_drop_the_next_datagram(fixtures_dir: Path, tmp_path: Path,
                                                                        stale: str) -> None:
    meta = fixtures_dir / f"{OS2}.json"
    lidar = [p for p in sdk_datagrams(fixtures_dir / f"{OS2}.pcap", meta) if len(p) == 24832]
    pcap = tmp_path / "stale.pcap"
    _stale_capture(pcap, lidar, stale)
    (tmp_path / "stale.json").write_text(meta.read_text())
    rep = PcapReadReport()
    ours = [p for _, _, p in read_pcap_packets(pcap, report=rep)]
    assert ours == lidar  # every datagram, byte for byte
    theirs = [p for p in sdk_datagrams(pcap, tmp_path / "stale.json")]
    if stale == "last":
        assert len(theirs) == len(lidar) - 1  # ouster-sdk 1.0.1 loses this one
    else:
        assert theirs == ours
    if stale != "old":
        assert rep.fragments_superseded == 1 and any("stale IPv4 fragment" in line for line in rep.damage())
    else:
        assert rep.fragments_abandoned == 1  # timed out: the earlier datagram is reported lost


def test_sdk_packet_types(fixtures_dir: Path) -> None:
    """The datagram sizes ouster-sdk classifies as lidar / IMU packets are the ones our decoder does."""
    src = PcapPacketSource(str(fixtures_dir / f"{OS2}.pcap"), meta=[str(fixtures_dir / f"{OS2}.json")])
    kinds = {(type(p).__name__, len(np.asarray(p.buf))) for _, p in src}
    pf = core.PacketFormat(src.sensor_info[0])
    assert kinds == {("LidarPacket", pf.lidar_packet_size), ("ImuPacket", pf.imu_packet_size)}


def test_octo_info_accepts_a_pcap(fixtures_dir: Path, tmp_path: Path) -> None:
    from click.testing import CliRunner

    from app.cli import octo

    result = CliRunner().invoke(octo, ["info", str(fixtures_dir / f"{OS2}.pcap")])
    assert result.exit_code == 0, result.output
    assert "udp_profile_lidar RNG19_RFL8_SIG16_NIR16" in result.output
    lines = {line.split()[0]: line.split() for line in result.output.splitlines() if line.startswith("udp:")}
    assert lines["udp:7502"][1:3] == ["lidar", "64"] and lines["udp:7503"][1:3] == ["imu", "10"]
    legacy = CliRunner().invoke(octo, ["info", str(fixtures_dir / OS1_LEGACY[0])])
    assert legacy.exit_code == 0 and "udp_profile_lidar LEGACY" in legacy.output
    cut = tmp_path / "cut.pcap"
    cut.write_bytes((fixtures_dir / f"{OS2}.pcap").read_bytes()[:-3000])
    damaged = CliRunner().invoke(octo, ["info", str(cut)])
    assert damaged.exit_code == 1 and "truncated inside record 73" in damaged.output
    empty = tmp_path / "empty.pcap"
    empty.write_bytes(b"")
    result = CliRunner().invoke(octo, ["info", str(empty)])
    assert result.exit_code == 1 and "empty" in result.output and "truncated" not in result.output
