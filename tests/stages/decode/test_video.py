"""Decode-side HEVC: encoding names, lossless remux to MP4, random access, bad packets, real bear clip."""

from pathlib import Path

import av
import numpy as np
import pytest

from stages.decode.codecs.hevc import (
    HevcRemuxer,
    RemuxStats,
    VideoFormatError,
    VideoReader,
    annexb_nal_types,
    nv12_frame_md5s,
    parse_ffmpeg_encoding,
    remux_annexb_file,
)
from stages.simulate.video import FFMPEG_ENCODING, HevcEncoder, HevcPacket

W, H, N, GOP = 160, 120, 40, 15


@pytest.fixture(scope="module")
def packets() -> list[HevcPacket]:
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    enc = HevcEncoder(W, H, gop=GOP)
    out: list[HevcPacket] = []
    for i in range(N):
        r = 128 + 100 * np.sin(0.06 * (xx - 3 * i)) * np.cos(0.05 * (yy + 2 * i))
        rgb = np.stack([r, 255 - r, np.full_like(r, 4.0 * i)], -1).astype(np.uint8)
        out += enc.encode(rgb)
    return out + enc.flush()


@pytest.fixture(scope="module")
def direct_nv12(packets: list[HevcPacket]) -> list[np.ndarray]:
    """The packets decoded straight from memory with a raw CodecContext: the truth for the MP4 path."""
    dec = av.CodecContext.create("hevc", "r")
    frames = [f for p in packets for f in dec.decode(av.Packet(p.data))] + dec.decode(None)
    return [f.to_ndarray(format="nv12") for f in frames]


def _remux(path: Path, packets: list[HevcPacket]) -> tuple[list[int | None], RemuxStats]:
    with HevcRemuxer(path, W, H) as remuxer:
        indices = [remuxer.add(p.data, p.pts, p.is_keyframe) for p in packets]
    return indices, remuxer.close()


def test_parse_ffmpeg_encoding() -> None:
    assert parse_ffmpeg_encoding(FFMPEG_ENCODING) == "hevc"
    for name in ("libx265", "hevc_nvenc", "hevc_vaapi", "HEVC;yuv420p;mono8;mono8", "h265"):
        assert parse_ffmpeg_encoding(name) == "hevc"
    for bad in ("libx264", "h264;yuv420p;bgr8;bgr8", "", "vp9"):
        with pytest.raises(VideoFormatError, match="not supported"):
            parse_ffmpeg_encoding(bad)


def test_annexb_nal_types(packets: list[HevcPacket]) -> None:
    assert annexb_nal_types(packets[0].data)[:3] == [32, 33, 34]
    assert annexb_nal_types(packets[1].data) == [1]
    for bad in (b"", b"\x12\x34\x56\x78", b"\x00\x00\x00\x01\x80\x01abc", b"\x00\x00\x01\x40\x01\x0c"):
        with pytest.raises(VideoFormatError):
            annexb_nal_types(bad)


def test_bear_fixture_md5_through_remux_and_reader(fixtures_dir: Path, tmp_path: Path) -> None:
    clip = fixtures_dir / "hevc_bear_320x180"
    expected = (clip / "bear.h265.md5").read_text().split()
    stats = remux_annexb_file(clip / "bear.h265", tmp_path / "bear.mp4")
    assert (stats.n_frames, stats.n_bad, stats.n_skipped_before_keyframe) == (30, 0, 0)
    assert nv12_frame_md5s(tmp_path / "bear.mp4") == expected  # 30/30, presentation order
    with VideoReader(tmp_path / "bear.mp4", pixel_format="rgb24") as reader:
        assert (reader.num_frames, reader.width, reader.height) == (30, 320, 180)
        assert reader.frame(29).shape == (180, 320, 3)


def test_remux_is_lossless(tmp_path: Path, packets: list[HevcPacket], direct_nv12: list[np.ndarray]) -> None:
    out = tmp_path / "cam.mp4"
    indices, stats = _remux(out, packets)
    assert indices == list(range(N))
    assert stats.n_frames == N and stats.n_bad == 0 and stats.n_keyframe_flag_mismatch == 0
    assert out.is_file() and not (tmp_path / "cam.mp4.partial").exists()
    with VideoReader(out, pixel_format="nv12") as reader:
        assert reader.num_frames == N
        assert list(reader.keyframe_indices) == list(range(0, N, GOP))
        decoded = list(reader.frames())
    assert [i for i, _ in decoded] == list(range(N))
    for (_, got), want in zip(decoded, direct_nv12, strict=True):
        np.testing.assert_array_equal(got, want)


def test_random_access_from_mid_gop(
    tmp_path: Path, packets: list[HevcPacket], direct_nv12: list[np.ndarray]
) -> None:
    out = tmp_path / "cam.mp4"
    _remux(out, packets)
    with VideoReader(out, pixel_format="nv12") as reader:
        for index in (22, 23, 7, 39, 0, 16, 29, 30):  # forward, backward, across keyframes
            np.testing.assert_array_equal(reader.frame(index), direct_nv12[index])
        got = dict(reader.frames(17, 33))
        assert sorted(got) == list(range(17, 33))
        for index, frame in got.items():
            np.testing.assert_array_equal(frame, direct_nv12[index])
        with pytest.raises(IndexError):
            reader.frame(N)
    with VideoReader(out, pixel_format="gray") as reader:
        assert reader.frame(5).shape == (H, W)


def test_corrupted_packet_is_counted_and_skipped(
    tmp_path: Path, packets: list[HevcPacket], direct_nv12: list[np.ndarray]
) -> None:
    bad = list(packets)
    bad[20] = HevcPacket(data=bytes(range(7, 207)), pts=20, is_keyframe=False)  # no start code
    out = tmp_path / "cam.mp4"
    indices, stats = _remux(out, bad)
    kept = list(range(20)) + list(range(30, N))  # 21..29 lost their reference chain until keyframe 30
    assert indices == list(range(20)) + [None] * 10 + list(range(20, 30))
    assert stats.n_bad == 1 and stats.bad_packet_indices == (20,)
    assert stats.n_skipped_after_error == 9 and stats.n_frames == len(kept)
    with VideoReader(out, pixel_format="nv12") as reader:
        assert reader.num_frames == len(kept)
        for (_, got), source in zip(reader.frames(), kept, strict=True):
            np.testing.assert_array_equal(got, direct_nv12[source])
        np.testing.assert_array_equal(reader.frame(24), direct_nv12[34])  # random access after the gap


def test_stream_starting_mid_gop_waits_for_keyframe(
    tmp_path: Path, packets: list[HevcPacket], direct_nv12: list[np.ndarray]
) -> None:
    out = tmp_path / "late.mp4"
    flags_wrong = [HevcPacket(p.data, p.pts, not p.is_keyframe) if p.pts == 33 else p for p in packets[5:]]
    indices, stats = _remux(out, flags_wrong)
    assert indices[:10] == [None] * 10 and indices[10] == 0
    assert stats.n_skipped_before_keyframe == 10 and stats.n_keyframe_flag_mismatch == 1
    with VideoReader(out, pixel_format="nv12") as reader:
        np.testing.assert_array_equal(reader.frame(3), direct_nv12[18])


def test_no_keyframe_writes_no_file(tmp_path: Path, packets: list[HevcPacket]) -> None:
    out = tmp_path / "none.mp4"
    _, stats = _remux(out, packets[1:10])
    assert stats.n_frames == 0 and stats.n_skipped_before_keyframe == 9
    assert not out.exists() and not (tmp_path / "none.mp4.partial").exists()


def test_exception_inside_with_leaves_no_file(tmp_path: Path, packets: list[HevcPacket]) -> None:
    out = tmp_path / "aborted.mp4"
    with pytest.raises(KeyError), HevcRemuxer(out, W, H) as remuxer:
        for p in packets[:5]:
            remuxer.add(p.data, p.pts, p.is_keyframe)
        raise KeyError("caller failed mid-stream")
    assert not out.exists() and not (tmp_path / "aborted.mp4.partial").exists()
