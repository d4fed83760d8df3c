"""Ouster test packets made by ouster-sdk itself: metadata for any lidar profile / beams / columns (our simulator's
metadata with the profile changed), frames of random field values encoded with `core.frame_to_packets`, a pcap
writer, and what ouster-sdk's own pcap packet source + FrameBatcher make of a pcap (the reference decode)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
from ouster.sdk import core
from ouster.sdk.pcap import PcapPacketSource

from stages.simulate.lidar import ouster_metadata_json

N_FRAMES = 3


def profile_metadata(profile: str, rows: int = 64, cols: int = 1024, rate_hz: int = 10) -> str:
    """Complete sensor metadata JSON (our simulator's) with another udp_profile_lidar, and `rows` beams."""
    base_rows = rows if rows in (32, 64, 128) else 32
    meta = json.loads(ouster_metadata_json(base_rows, cols, rate_hz))
    meta["lidar_data_format"]["udp_profile_lidar"] = profile
    meta["config_params"]["udp_profile_lidar"] = profile
    if rows != base_rows:  # e.g. a 16-beam unit: keep the first `rows` beams
        bi = meta["beam_intrinsics"]
        bi["beam_altitude_angles"] = bi["beam_altitude_angles"][:rows]
        bi["beam_azimuth_angles"] = bi["beam_azimuth_angles"][:rows]
        meta["lidar_data_format"]["pixels_per_column"] = rows
        meta["lidar_data_format"]["pixel_shift_by_row"] = meta["lidar_data_format"]["pixel_shift_by_row"][:rows]
    text = json.dumps(meta)
    info = core.SensorInfo(text)
    assert info.format.udp_profile_lidar.name == profile and info.format.pixels_per_column == rows
    return text


def sdk_packets(meta: str, n_frames: int = N_FRAMES, seed: int = 0) -> list[bytes]:
    """`n_frames` frames of random field values, encoded by ouster-sdk (`frame_to_packets`), in firing order."""
    info = core.SensorInfo(meta)
    pf = core.PacketFormat(info)
    rng = np.random.default_rng(seed)
    w = info.format.columns_per_frame
    out: list[bytes] = []
    for k in range(n_frames):
        frame = core.LidarFrame(info)
        for f in frame.fields:
            a = frame.field(f)
            if a.dtype.kind == "f":
                a[:] = rng.uniform(0, 1, a.shape).astype(a.dtype)
            else:
                a[:] = rng.integers(0, np.iinfo(a.dtype).max, a.shape, dtype=np.uint64).astype(a.dtype)
        frame.frame_id = 500 + k
        frame.timestamp[:] = 1_000_000_000 + k * 100_000_000 + np.arange(w, dtype=np.uint64) * (100_000_000 // w)
        frame.measurement_id[:] = np.arange(w)
        frame.status[:] = 0xFFFFFFFF
        packets = core.frame_to_packets(frame, pf, info.init_id, int(info.sn))
        out += [bytes(np.asarray(p.buf)) for p in packets]
    return out


def write_pcap(path: Path, datagrams: list[tuple[int, bytes]], t0_ns: int = 1_700_000_000 * 10**9) -> None:
    """A microsecond little-endian Ethernet pcap, one unfragmented IPv4/UDP frame per (port, payload)."""
    out = [struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1)]
    for i, (port, payload) in enumerate(datagrams):
        udp = struct.pack(">HHHH", 40000, port, 8 + len(payload), 0) + payload
        ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), i & 0xFFFF, 0x4000, 64, 17, 0,
                         bytes([10, 5, 5, 1]), bytes([10, 5, 5, 2])) + udp
        eth = b"\xff" * 6 + b"\x02" * 6 + b"\x08\x00" + ip
        t_us = t0_ns // 1000 + i * 100
        out.append(struct.pack("<IIII", t_us // 10**6, t_us % 10**6, len(eth), len(eth)) + eth)
    path.write_bytes(b"".join(out))


def sdk_frames(pcap: Path, meta_path: Path) -> list[core.LidarFrame]:
    """What ouster-sdk's own pcap packet source and FrameBatcher give (every frame the batcher releases)."""
    src = PcapPacketSource(str(pcap), meta=[str(meta_path)])
    info = src.sensor_info[0]
    batcher = core.FrameBatcher(info)
    frame = core.LidarFrame(info)
    frames = []
    for _, packet in src:
        if isinstance(packet, core.LidarPacket) and batcher.batch(packet, frame):
            frames.append(frame)
            frame = core.LidarFrame(info)
    src.close()
    return frames
