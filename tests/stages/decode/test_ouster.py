"""Ouster decoding: both real pcaps decode to their known frames; bad packets are classified and counted."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from ouster.sdk import core

from stages.decode.codecs.ouster import OusterScanDecoder
from stages.decode.codecs.ouster_pcap import PcapError, iter_pcap_scans, metadata_beside, read_pcap_packets

OS2 = "ouster_os2_128_single/OS-2-128-U1_v2.3.0_1024x10.pcap"
OS1_LEGACY = "ouster_os1_64_legacy_fw20/OS-1-64_1024x10_fw20.pcap"


def column_span_ms(scan) -> float:
    t = scan.t_dev_ns[(scan.status & 1) != 0]
    return float(t.max() - t.min()) / 1e6


@pytest.fixture(scope="module")
def os2(fixtures_dir: Path) -> tuple[str, list[bytes], list[bytes]]:
    """(metadata JSON, 64 lidar payloads, 10 IMU payloads) of the OS2-128 fixture, in capture order."""
    pcap = fixtures_dir / OS2
    meta = metadata_beside(pcap).read_text()
    payloads = [p for _, _, p in read_pcap_packets(pcap)]
    lidar = [p for p in payloads if len(p) == 24832]
    imu = [p for p in payloads if len(p) == 48]
    assert (len(lidar), len(imu), len(payloads)) == (64, 10, 74)
    return meta, lidar, imu


def with_frame_id(meta: str, payload: bytes, frame_id: int) -> bytes:
    """A copy of a lidar packet with another frame id (ouster-sdk's own setter)."""
    info = core.SensorInfo(meta)
    pf = core.PacketFormat(info)
    pkt = core.LidarPacket(pf)
    np.asarray(pkt.buf)[:] = np.frombuffer(payload, np.uint8)
    pf.set_frame_id(pkt, frame_id)
    return bytes(np.asarray(pkt.buf))


def with_init_id(meta: str, payload: bytes, init_id: int) -> bytes:
    """A copy with another init_id: bytes 4-6 (u24 LE) of the eUDP packet header (checked with the SDK)."""
    buf = bytearray(payload)
    buf[4:7] = init_id.to_bytes(3, "little")
    assert core.PacketFormat(core.SensorInfo(meta)).init_id(np.frombuffer(bytes(buf), np.uint8)) == init_id
    return bytes(buf)


def replay(meta: str, lidar: list[bytes], n_frames: int, first_id: int = 1259) -> list[bytes]:
    return [with_frame_id(meta, p, first_id + k) for k in range(n_frames) for p in lidar]


def feed(dec: OusterScanDecoder, packets: list[bytes]) -> list:
    scans = []
    for i, p in enumerate(packets):
        scans += dec.add_packet(p, i)
    return scans + dec.finish()


# ------------------------------------------------------------------ real fixtures
def test_os2_128_fixture_decodes_to_one_full_frame(fixtures_dir: Path) -> None:
    pcap = fixtures_dir / OS2
    dec = OusterScanDecoder(metadata_beside(pcap).read_text())
    scans = list(iter_pcap_scans(pcap, dec))
    assert len(scans) == 1
    s = scans[0]
    assert s.frame_id == 1259
    assert s.range_mm.shape == (128, 1024) and s.range_mm.dtype == np.uint32
    assert s.signal.shape == s.nir.shape == s.reflectivity.shape == (128, 1024)
    assert s.t_dev_ns.dtype == np.int64 and s.t_dev_ns.shape == (1024,)
    assert s.complete and s.n_valid_columns == 1024 and s.n_missing_packets == 0
    assert np.all(s.status & 1) and np.array_equal(s.measurement_id, np.arange(1024))
    assert np.all(np.diff(s.t_dev_ns) > 0)
    assert 99.8 < column_span_ms(s) < 100.0  # 1023 columns at 10 Hz = 99.90 ms nominal
    nonzero = s.range_mm[s.range_mm != 0]
    assert round(nonzero.size / s.range_mm.size, 2) == 0.91
    assert round(nonzero.max() / 1000, 1) == 331.6
    assert round(float(np.median(nonzero)) / 1000, 2) == 13.50
    st = dec.stats
    assert (st.packets, st.lidar_packets, st.imu_packets, st.malformed_packets) == (74, 64, 10, 0)
    assert (st.scans, st.complete_scans, st.dropped_packets, st.edge_missing_packets) == (1, 1, 0, 0)
    assert st.init_id_mismatch_packets == 0 and st.prod_sn_mismatch_packets == 0
    assert len(s.packet_indices) == 64
    imu = dec.imu_table()
    assert imu["accel_mps2"].shape == (10, 3) and imu["t_dev_ns"].dtype == np.int64
    assert np.all(np.abs(np.linalg.norm(imu["accel_mps2"], axis=1) - 9.81) < 0.5)  # gravity dominates
    assert np.all(np.abs(np.diff(imu["t_dev_ns"]) - 10_000_000) < 1_000)  # 100 Hz IMU, sub-microsecond jitter
    payloads = [p for _, _, p in read_pcap_packets(pcap)]
    pkt = core.ImuPacket(dec.pf)  # the SDK's own SI conversion of the first IMU packet
    np.asarray(pkt.buf)[:] = np.frombuffer(payloads[int(imu["index"][0])], np.uint8)
    np.testing.assert_allclose(imu["accel_mps2"][0], pkt.accel()[0], rtol=1e-6)
    np.testing.assert_allclose(imu["gyro_radps"][0], pkt.gyro()[0], rtol=1e-6)
    assert imu["t_dev_ns"][0] == pkt.timestamp()[0]


def test_os1_64_legacy_fw20_fixture_decodes_to_one_full_frame(fixtures_dir: Path) -> None:
    pcap = fixtures_dir / OS1_LEGACY
    meta_path = metadata_beside(pcap)
    assert meta_path.name == "OS-1-64_sensor_config_reduced.json"
    dec = OusterScanDecoder(meta_path.read_text())
    scans = list(iter_pcap_scans(pcap, dec))
    assert len(scans) == 1
    s = scans[0]
    assert s.frame_id == 189 and s.range_mm.shape == (64, 1024)
    assert s.complete and s.n_valid_columns == 1024
    assert np.all(s.status == 0xFFFFFFFF)
    assert int(np.count_nonzero(s.range_mm)) == 16749
    assert int(s.range_mm.max()) == 78859
    assert round(column_span_ms(s), 2) == 99.86
    st = dec.stats
    assert (st.lidar_packets, st.imu_packets, st.malformed_packets, st.scans) == (64, 11, 0, 1)
    assert dec.imu_table()["t_dev_ns"].shape == (11,)


def test_decoder_matches_plain_ouster_sdk_batching(os2) -> None:
    meta, lidar, _ = os2
    packets = replay(meta, lidar, 3)
    ours = feed(OusterScanDecoder(meta), packets)
    info = core.SensorInfo(meta)
    pf = core.PacketFormat(info)
    batcher, frame, pkt = core.FrameBatcher(info), core.LidarFrame(info), core.LidarPacket(pf)
    ref = []
    for p in packets:
        np.asarray(pkt.buf)[:] = np.frombuffer(p, np.uint8)
        if batcher.batch(pkt, frame):
            ref.append(frame)
            frame = core.LidarFrame(info)
    ref.append(frame)  # the last frame, never returned by batch()
    assert [s.frame_id for s in ours] == [f.frame_id for f in ref] == [1259, 1260, 1261]
    for s, f in zip(ours, ref, strict=True):
        assert np.array_equal(s.range_mm, f.field("RANGE"))
        assert np.array_equal(s.t_dev_ns, f.timestamp.astype(np.int64))
        assert s.complete
    assert [list(s.packet_indices) for s in ours] == [list(range(k * 64, k * 64 + 64)) for k in range(3)]


# --------------------------------------------------------------- bad packets
def test_changed_init_id_is_reported_and_skipped(os2) -> None:
    meta, lidar, _ = os2
    packets = replay(meta, lidar, 3)
    for i in (70, 71, 72):
        packets[i] = with_init_id(meta, packets[i], 123)
    dec = OusterScanDecoder(meta)
    scans = feed(dec, packets)
    st = dec.stats
    assert st.init_id_mismatch_packets == 3
    assert st.init_id_mismatch_first_index == 70
    assert st.init_id_mismatch_values == {123: 3}
    assert not st.mismatched_packets_decoded
    assert [s.frame_id for s in scans] == [1259, 1260, 1261]
    assert [s.complete for s in scans] == [True, False, True]
    assert scans[1].n_missing_packets == 3 and scans[1].n_valid_columns == 1024 - 3 * 16
    assert st.dropped_packets == 3 and st.incomplete_frame_ids == [1260]


def test_soft_id_check_decodes_mismatching_packets(os2) -> None:
    meta, lidar, _ = os2
    packets = replay(meta, lidar, 2)
    for i in range(64, 128):
        packets[i] = with_init_id(meta, packets[i], 777)
    dec = OusterScanDecoder(meta, soft_id_check=True)
    scans = feed(dec, packets)
    assert dec.stats.init_id_mismatch_packets == 64 and dec.stats.mismatched_packets_decoded
    assert [(s.frame_id, s.complete) for s in scans] == [(1259, True), (1260, True)]


def test_truncated_and_odd_sized_packets_are_malformed(os2) -> None:
    meta, lidar, imu = os2
    packets = [*lidar[:10], lidar[10][:-100], *lidar[10:], b"\x00" * 7, imu[0]]
    dec = OusterScanDecoder(meta)
    scans = feed(dec, packets)
    st = dec.stats
    assert st.malformed_packets == 2
    assert st.malformed_indices == [10, 65]
    assert st.malformed_sizes == {24732: 1, 7: 1}
    assert st.imu_packets == 1 and st.lidar_packets == 64
    assert len(scans) == 1 and scans[0].complete  # the intact copy of packet 10 was also fed


def test_dropped_packets_make_an_incomplete_scan(os2) -> None:
    meta, lidar, _ = os2
    packets = replay(meta, lidar, 3)
    keep = [p for i, p in enumerate(packets) if i not in (64 + 10, 64 + 11, 64 + 63)]
    dec = OusterScanDecoder(meta)
    scans = feed(dec, keep)
    assert [s.complete for s in scans] == [True, False, True]
    bad = scans[1]
    assert bad.frame_id == 1260 and bad.n_missing_packets == 3
    assert bad.n_valid_columns == 1024 - 48
    assert np.all(bad.status[160:192] == 0) and np.all(bad.t_dev_ns[160:192] == 0)
    assert np.all(bad.status[1008:] == 0) and np.all(bad.status[:160] & 1)
    st = dec.stats
    assert (st.dropped_packets, st.edge_missing_packets, st.incomplete_scans) == (3, 0, 1)
    assert st.incomplete_frame_ids == [1260]


def test_recording_edges_count_as_edge_not_dropped(os2) -> None:
    meta, lidar, _ = os2
    packets = replay(meta, lidar, 3)[5:-7]  # starts 5 packets into a frame, ends 7 before its end
    dec = OusterScanDecoder(meta)
    scans = feed(dec, packets)
    assert [s.complete for s in scans] == [False, True, False]
    assert (scans[0].n_missing_packets, scans[2].n_missing_packets) == (5, 7)
    assert (dec.stats.dropped_packets, dec.stats.edge_missing_packets) == (0, 12)


def test_finish_returns_frames_held_in_the_sdk_reorder_cache(os2) -> None:
    meta, lidar, _ = os2
    packets = replay(meta, lidar, 2)[:66]  # one frame and 2 packets of the next
    dec = OusterScanDecoder(meta)
    assert [s for i, p in enumerate(packets) for s in dec.add_packet(p, i)] == []
    scans = dec.finish()
    got = [(s.frame_id, s.complete, s.n_valid_columns) for s in scans]
    assert got == [(1259, True, 1024), (1260, False, 32)]
    assert list(scans[1].packet_indices) == [64, 65]
    assert dec.finish() == []


def test_late_packet_is_counted_and_frame_id_restart_is_recovered(os2) -> None:
    meta, lidar, _ = os2
    first = replay(meta, lidar, 2, first_id=500)
    late = [*first[:70], first[3], *first[70:]]  # a packet of frame 500 after frame 500 was emitted
    restarted = replay(meta, lidar, 2, first_id=10)  # the frame id goes back: ouster-sdk alone drops these
    dec = OusterScanDecoder(meta)
    scans = feed(dec, late + restarted)
    assert [(s.frame_id, s.complete) for s in scans] == [(500, True), (501, True), (10, True), (11, True)]
    assert dec.stats.late_packets == 1 and dec.stats.frame_id_restarts == 1
    assert dec.stats.dropped_packets == 0


def test_ndarray_and_bytes_payloads_decode_alike(os2) -> None:
    meta, lidar, _ = os2
    a = feed(OusterScanDecoder(meta), lidar)
    b = feed(OusterScanDecoder(meta), [np.frombuffer(p, np.uint8) for p in lidar])
    assert np.array_equal(a[0].range_mm, b[0].range_mm) and np.array_equal(a[0].signal, b[0].signal)


# ---------------------------------------------------------------------- pcap
def write_pcap(
    path: Path,
    datagrams: list[tuple[int, int, bytes]],
    mtu: int = 1500,
    vlan: bool = False,
    reverse_fragments: bool = False,
) -> None:
    """A nanosecond big-endian pcap with each UDP datagram fragmented to `mtu`-byte IPv4 packets."""
    out = [struct.pack(">IHHiIII", 0xA1B23C4D, 2, 4, 0, 0, 65535, 1)]
    for ident, (t_ns, port, payload) in enumerate(datagrams):
        udp = struct.pack(">HHHH", 7502, port, 8 + len(payload), 0) + payload
        step = (mtu - 20) // 8 * 8
        frags = [(off, udp[off : off + step]) for off in range(0, len(udp), step)]
        if reverse_fragments:
            frags = frags[::-1]
        for off, chunk in frags:
            more = off + len(chunk) < len(udp)
            flags_offset = (0x2000 if more else 0) | off // 8
            ip = (
                struct.pack(
                    ">BBHHHBBH4s4s",
                    0x45,
                    0,
                    20 + len(chunk),
                    ident,
                    flags_offset,
                    64,
                    17,
                    0,
                    bytes([10, 5, 5, 1]),
                    bytes([10, 5, 5, 2]),
                )
                + chunk
            )
            eth = b"\xff" * 6 + b"\x02" * 6 + (b"\x81\x00\x00\x05" if vlan else b"") + b"\x08\x00" + ip
            out.append(struct.pack(">IIII", t_ns // 10**9, t_ns % 10**9, len(eth), len(eth)) + eth)
    path.write_bytes(b"".join(out))


def test_pcap_reader_reassembles_fragmented_packets(tmp_path: Path, os2) -> None:
    meta, lidar, imu = os2
    datagrams = [(1_650_000_000_123_456_789 + k * 1_562_500, 7502, p) for k, p in enumerate(lidar)]
    datagrams.insert(5, (1_650_000_000_130_000_000, 7503, imu[0]))
    pcap = tmp_path / "frag.pcap"
    write_pcap(pcap, datagrams, vlan=True, reverse_fragments=True)
    got = list(read_pcap_packets(pcap))
    assert [(t, port, len(p)) for t, port, p in got] == [(t, port, len(p)) for t, port, p in datagrams]
    assert all(g[2] == d[2] for g, d in zip(got, datagrams, strict=True))
    assert [p for _, _, p in read_pcap_packets(pcap, imu_port=7503)] == [imu[0]]
    (tmp_path / "frag.json").write_text(meta)
    scans = list(iter_pcap_scans(pcap, OusterScanDecoder(metadata_beside(pcap).read_text())))
    assert len(scans) == 1 and scans[0].complete


def test_pcap_reader_rejects_non_pcap_and_survives_a_cut_file(tmp_path: Path, os2) -> None:
    _, lidar, _ = os2
    bad = tmp_path / "x.pcap"
    bad.write_bytes(b"\x0a\x0d\x0d\x0a" + b"\x00" * 40)
    with pytest.raises(PcapError, match="pcapng"):
        list(read_pcap_packets(bad))
    with pytest.raises(PcapError, match="not found"):
        list(read_pcap_packets(tmp_path / "missing.pcap"))
    cut = tmp_path / "cut.pcap"
    write_pcap(cut, [(10**18, 7502, p) for p in lidar[:3]], mtu=9000)
    cut.write_bytes(cut.read_bytes()[:-1000])
    assert len(list(read_pcap_packets(cut))) == 2
