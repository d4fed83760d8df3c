"""HevcEncoder: FFMPEGPacket-like Annex-B packets that decode one-for-one, GOP structure, determinism."""

import re

import av
import numpy as np
import pytest

from stages.simulate.video import FFMPEG_ENCODING, HevcEncoder, HevcPacket

W, H, N, GOP = 160, 120, 40, 15


def _rgb_frames(n: int = N) -> list[np.ndarray]:
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    frames = []
    for i in range(n):
        r = 128 + 90 * np.sin(0.07 * (xx - 2 * i)) * np.cos(0.05 * (yy + i))
        g = 128 + 80 * np.cos(0.04 * (xx + yy) + 0.1 * i)
        b = np.full_like(r, 60.0 + i)
        frames.append(np.clip(np.stack([r, g, b], -1), 0, 255).astype(np.uint8))
    return frames


def _encode(frames: list[np.ndarray], bit_rate_bps: int | None = None) -> list[HevcPacket]:
    enc = HevcEncoder(W, H, gop=GOP, bit_rate_bps=bit_rate_bps)
    packets = [p for f in frames for p in enc.encode(f)]
    return packets + enc.flush()


def _nal_types(data: bytes) -> list[int]:
    return [(data[m.end()] >> 1) & 0x3F for m in re.finditer(b"\x00\x00\x01", data)]


@pytest.fixture(scope="module")
def packets() -> list[HevcPacket]:
    return _encode(_rgb_frames())


def test_each_packet_decodes_to_its_frame_in_order(packets: list[HevcPacket]) -> None:
    assert [p.pts for p in packets] == list(range(N))
    dec = av.CodecContext.create("hevc", "r")
    dec.thread_type = "SLICE"  # no frame-threading lag: a frame per packet, or B-frames would show
    for p in packets:
        pkt = av.Packet(p.data)
        pkt.pts = p.pts
        frames = dec.decode(pkt)
        assert [f.pts for f in frames] == [p.pts]
        assert (frames[0].width, frames[0].height, frames[0].format.name) == (W, H, "yuv420p")
    assert dec.decode(None) == []


def test_keyframes_every_gop_with_in_band_headers(packets: list[HevcPacket]) -> None:
    assert [p.pts for p in packets if p.is_keyframe] == list(range(0, N, GOP))
    for p in packets:
        assert p.data.startswith(b"\x00\x00\x00\x01")  # Annex-B
        types = _nal_types(p.data)
        has_headers = {32, 33, 34}.issubset(types)  # VPS, SPS, PPS
        has_idr = bool({19, 20}.intersection(types))
        assert has_headers == p.is_keyframe and has_idr == p.is_keyframe, (p.pts, types)


def test_reconstruction_error_is_small(packets: list[HevcPacket]) -> None:
    dec = av.CodecContext.create("hevc", "r")
    decoded = []
    for p in packets:
        decoded += [f.to_ndarray(format="rgb24") for f in dec.decode(av.Packet(p.data))]
    decoded += [f.to_ndarray(format="rgb24") for f in dec.decode(None)]
    err = np.abs(np.stack(decoded).astype(int) - np.stack(_rgb_frames()).astype(int))
    assert err.mean() < 3.0
    assert np.percentile(err, 99) < 12


def test_encoding_is_byte_identical(packets: list[HevcPacket]) -> None:
    assert _encode(_rgb_frames()) == packets


def test_grey_float_input_round_trips() -> None:
    yy, xx = np.mgrid[0:H, 0:W]
    frames = [(0.5 + 0.4 * np.sin(0.1 * xx + 0.05 * yy + 0.2 * i)).astype(np.float32) for i in range(5)]
    enc = HevcEncoder(W, H)
    packets = [p for f in frames for p in enc.encode(f)] + enc.flush()
    dec = av.CodecContext.create("hevc", "r")
    decoded = [f.to_ndarray(format="gray") for p in packets for f in dec.decode(av.Packet(p.data))]
    decoded += [f.to_ndarray(format="gray") for f in dec.decode(None)]
    err = np.abs(np.stack(decoded).astype(np.float64) / 255.0 - np.stack(frames))
    assert len(decoded) == 5 and err.mean() < 0.01


def test_bit_rate_mode_is_near_target() -> None:
    packets = _encode(_rgb_frames(), bit_rate_bps=400_000)
    bits_per_s = sum(len(p.data) for p in packets) * 8 / (N / 30)
    assert 0.6 * 400_000 < bits_per_s < 1.6 * 400_000


def test_bad_input_raises() -> None:
    with pytest.raises(ValueError, match="even"):
        HevcEncoder(161, 120)
    enc = HevcEncoder(W, H)
    with pytest.raises(ValueError, match="expected"):
        enc.encode(np.zeros((H, W, 3), np.float32))
    with pytest.raises(ValueError, match="expected"):
        enc.encode(np.zeros((H + 2, W), np.uint8))
    assert FFMPEG_ENCODING.split(";") == ["hevc", "yuv420p", "bgr8", "bgr8"]
