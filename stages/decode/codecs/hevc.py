"""HEVC video on the decode side: FFMPEGPacket encodings, lossless Annex-B -> MP4 remux, frame reader.

`HevcRemuxer` stream-copies Annex-B access units (one FFMPEGPacket.data each) into an MP4 without
re-encoding. The hvcC box comes from the VPS/SPS/PPS of the first keyframe (PyAV's extract_extradata
filter); the in-band parameter sets stay in the samples ('hev1'), so the MP4 decodes to exactly the
frames the packets decode to. Container timestamps are synthetic, like the reference's
`ffmpeg -fflags +genpts -r 100 -c:v copy`: pts = dts = frame index in the file, times `time_base`.
The true frame times belong in the caller's frame table, keyed by the frame index that `add` returns.

Packet policy (bad input is skipped and counted, never raised):
* malformed (not Annex-B, bad NAL header, reserved NAL type, no slice): skipped, counted in `n_bad`
  with its input index;
* before the first keyframe that carries VPS/SPS/PPS: skipped (`n_skipped_before_keyframe`);
* after a malformed packet, until the next keyframe: skipped (`n_skipped_after_error`), because their
  reference pictures are gone (the reference bag_to_video also resets and waits for a keyframe).
A keyframe is a packet holding an IRAP slice (NAL types 16..21); the caller's flag is only compared
with that (`n_keyframe_flag_mismatch`). Damage inside slice data cannot be seen without decoding, and
libavcodec conceals it silently, so such packets pass.

`VideoReader` indexes frames 0..N-1 in output (presentation) order. Random access seeks to the last
keyframe at or before the frame and decodes forward; this assumes every keyframe starts a closed GOP
(no RASL pictures), as with the rig's encoders (0 B-frames, IDR keyframes).
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Literal

import av
import numpy as np

logger = logging.getLogger(__name__)

_HEVC_NAMES = frozenset(
    {
        "hevc",
        "h265",
        "libx265",
        "x265",
        "hevc_nvenc",
        "nvenc_hevc",
        "hevc_vaapi",
        "hevc_qsv",
        "hevc_amf",
        "hevc_videotoolbox",
        "hevc_v4l2m2m",
        "hevc_cuvid",
    }
)

_VCL_TYPES = frozenset(range(0, 10)) | frozenset(range(16, 22))
_IRAP_TYPES = frozenset(range(16, 22))
_VALID_TYPES = _VCL_TYPES | frozenset(range(32, 41))  # + VPS SPS PPS AUD EOS EOB FD SEI(prefix, suffix)
_PARAMETER_SET_TYPES = frozenset({32, 33, 34})  # VPS, SPS, PPS

PixelFormat = Literal["rgb24", "gray", "nv12"]


class VideoFormatError(ValueError):
    """A video input (encoding string, packet stream or file) that cannot be used as given."""


def parse_ffmpeg_encoding(encoding: str) -> str:
    """FFmpeg decoder name for an FFMPEGPacket.encoding, e.g. "hevc;yuv420p;bgr8;bgr8" or "libx265" -> "hevc".

    The first ';'-separated token is the codec; encoder names of older bags map to their decoder.
    """
    token = encoding.split(";", 1)[0].strip().lower()
    if token in _HEVC_NAMES:
        return "hevc"
    raise VideoFormatError(
        f"FFMPEGPacket encoding {encoding!r}: codec {token!r} is not supported; only HEVC is "
        f"(one of {sorted(_HEVC_NAMES)}). Re-record with an HEVC encoder or add a decoder for it."
    )


def annexb_nal_types(data: bytes) -> list[int]:
    """NAL unit types of an Annex-B HEVC access unit, in order; raises VideoFormatError if malformed."""
    if not (data.startswith(b"\x00\x00\x01") or data.startswith(b"\x00\x00\x00\x01")):
        raise VideoFormatError(f"packet of {len(data)} B does not start with an Annex-B start code")
    types: list[int] = []
    pos = data.find(b"\x00\x00\x01")
    while pos != -1:
        start = pos + 3
        nxt = data.find(b"\x00\x00\x01", start)
        end = len(data) if nxt == -1 else nxt
        if end - start < 3:
            raise VideoFormatError(f"NAL unit at byte {start} is {end - start} B, shorter than a header")
        b0, b1 = data[start], data[start + 1]
        nal_type = (b0 >> 1) & 0x3F
        layer_id = ((b0 & 1) << 5) | (b1 >> 3)
        if b0 & 0x80 or layer_id != 0 or b1 & 0x07 == 0 or nal_type not in _VALID_TYPES:
            raise VideoFormatError(
                f"NAL unit at byte {start} has an invalid header {b0:02x}{b1:02x} "
                f"(type {nal_type}, layer {layer_id}, temporal id + 1 = {b1 & 7})"
            )
        types.append(nal_type)
        pos = nxt
    if not _VCL_TYPES.intersection(types):
        raise VideoFormatError(f"packet holds no slice NAL unit (NAL types {types})")
    return types


@dataclass(frozen=True)
class RemuxStats:
    """Counts of one remux: frames written, packets skipped per reason, input indices of bad packets."""

    n_packets: int
    n_frames: int
    n_bad: int
    bad_packet_indices: tuple[int, ...]
    n_skipped_before_keyframe: int
    n_skipped_after_error: int
    n_keyframe_flag_mismatch: int


class HevcRemuxer:
    """Writes Annex-B HEVC packets into an MP4 at `out_path` by stream copy (see the module docstring).

    The file is written as `<out_path>.partial` and renamed on `close()`; if no frame was accepted no
    file is left. `width`, `height` (px) go into the MP4 header (decoders use the SPS).
    """

    def __init__(
        self, out_path: Path, width: int, height: int, time_base: Fraction = Fraction(1, 30)
    ) -> None:
        if width <= 0 or height <= 0:
            raise ValueError(f"video size {width}x{height} px for {out_path} must be positive")
        self.out_path = Path(out_path)
        self.width = int(width)
        self.height = int(height)
        self.time_base = Fraction(time_base)
        self._tmp_path = self.out_path.with_name(self.out_path.name + ".partial")
        self._container: av.container.OutputContainer | None = None
        self._stream: av.stream.Stream | None = None
        self._closed = False
        self._n_packets = 0
        self._n_frames = 0
        self._bad: list[int] = []
        self._n_before_key = 0
        self._n_after_error = 0
        self._n_flag_mismatch = 0
        self._awaiting_keyframe = False

    def add(self, data: bytes, pts: int, is_keyframe: bool) -> int | None:
        """Queue one access unit; returns its frame index in the MP4, or None if it was skipped.

        `pts` (FFMPEGPacket.pts) only labels log messages; the MP4 gets synthetic timestamps.
        """
        if self._closed:
            raise RuntimeError(f"HevcRemuxer for {self.out_path} is closed")
        index = self._n_packets
        self._n_packets += 1
        payload = bytes(data)
        try:
            types = annexb_nal_types(payload)
        except VideoFormatError as err:
            self._bad.append(index)
            self._awaiting_keyframe = self._n_frames > 0
            logger.warning("%s: skipping packet %d (pts %d): %s", self.out_path.name, index, pts, err)
            return None
        keyframe = not _IRAP_TYPES.isdisjoint(types)
        if keyframe != bool(is_keyframe):
            self._n_flag_mismatch += 1
        if self._container is None:
            if not (keyframe and _PARAMETER_SET_TYPES.issubset(types)):
                self._n_before_key += 1
                return None
            self._container, self._stream = self._open()
        elif self._awaiting_keyframe:
            if not keyframe:
                self._n_after_error += 1
                return None
            self._awaiting_keyframe = False
        assert self._container is not None and self._stream is not None
        packet = av.Packet(payload)
        packet.stream = self._stream
        packet.time_base = self.time_base
        packet.pts = packet.dts = self._n_frames
        packet.is_keyframe = keyframe
        self._container.mux(packet)
        self._n_frames += 1
        return self._n_frames - 1

    def close(self) -> RemuxStats:
        """Finish the MP4 (rename into place) and return the counts; safe to call twice."""
        if not self._closed:
            self._closed = True
            if self._container is not None:
                self._container.close()
                self._tmp_path.replace(self.out_path)
            else:
                logger.warning(
                    "%s: no decodable keyframe in %d packets; no file written", self.out_path, self._n_packets
                )
        return RemuxStats(
            n_packets=self._n_packets,
            n_frames=self._n_frames,
            n_bad=len(self._bad),
            bad_packet_indices=tuple(self._bad),
            n_skipped_before_keyframe=self._n_before_key,
            n_skipped_after_error=self._n_after_error,
            n_keyframe_flag_mismatch=self._n_flag_mismatch,
        )

    def __enter__(self) -> HevcRemuxer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        """Finish the file, or on an exception discard the partial file (nothing lands at out_path)."""
        if exc_type is None:
            self.close()
        elif not self._closed:
            self._closed = True
            if self._container is not None:
                self._container.close()
            self._tmp_path.unlink(missing_ok=True)

    def _open(self) -> tuple[av.container.OutputContainer, av.stream.Stream]:
        self.out_path.parent.mkdir(parents=True, exist_ok=True)
        container = av.open(str(self._tmp_path), mode="w", format="mp4")
        rate = 1 / self.time_base
        stream = container.add_mux_stream("hevc", rate=rate, width=self.width, height=self.height)
        stream.time_base = self.time_base
        return container, stream


def split_annexb_access_units(data: bytes) -> tuple[list[tuple[bytes, bool]], int, int]:
    """Split an Annex-B HEVC elementary stream into access units with libavcodec's parser.

    Returns ([(access unit, parser keyframe flag)] in decode order, width px, height px from the SPS).
    """
    ctx = av.CodecContext.create("hevc", "r")
    units = [(bytes(p), bool(p.is_keyframe)) for p in ctx.parse(data) + ctx.parse(None)]
    if not units or ctx.width <= 0 or ctx.height <= 0:
        raise VideoFormatError(f"{len(data)} B of input hold no HEVC access unit with an SPS")
    return units, int(ctx.width), int(ctx.height)


def remux_annexb_file(src: Path, dst: Path, time_base: Fraction = Fraction(1, 30)) -> RemuxStats:
    """Remux a raw Annex-B .h265/.hevc file into the MP4 `dst` through `HevcRemuxer`."""
    units, width, height = split_annexb_access_units(Path(src).read_bytes())
    with HevcRemuxer(dst, width, height, time_base) as remuxer:
        for i, (unit, is_keyframe) in enumerate(units):
            remuxer.add(unit, pts=i, is_keyframe=is_keyframe)
    return remuxer.close()


class VideoReader:
    """Frames of the first video stream of `path` (an MP4 from `HevcRemuxer`) by index.

    `pixel_format`: "rgb24" -> (H, W, 3) uint8; "gray" -> (H, W) uint8 (full range); "nv12" -> (H*3/2, W)
    uint8 whose bytes are the packed NV12 picture (Y plane, then interleaved UV).
    """

    def __init__(self, path: Path, pixel_format: PixelFormat = "rgb24") -> None:
        if pixel_format not in ("rgb24", "gray", "nv12"):
            raise ValueError(f"pixel_format {pixel_format!r} for {path}: use 'rgb24', 'gray' or 'nv12'")
        self.path = Path(path)
        self.pixel_format = pixel_format
        self._container = av.open(str(self.path))
        if not self._container.streams.video:
            self._container.close()
            raise VideoFormatError(f"{self.path} has no video stream")
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        pts: list[int] = []
        keys: list[bool] = []
        for packet in self._container.demux(self._stream):
            if packet.size == 0:
                continue
            pts.append(-1 if packet.pts is None else int(packet.pts))
            keys.append(bool(packet.is_keyframe))
        self._packet_pts = np.asarray(pts, np.int64)
        self.keyframe_indices = np.flatnonzero(np.asarray(keys, bool))
        if self.keyframe_indices.size == 0 or self.keyframe_indices[0] != 0:
            self._container.close()
            raise VideoFormatError(
                f"{self.path}: first packet is not a keyframe ({len(pts)} packets); remux it with HevcRemuxer"
            )
        self._reorders = bool(self._stream.codec_context.has_b_frames)
        self._cursor: Iterator[tuple[int, av.VideoFrame]] | None = None
        self._cursor_next = 0

    @property
    def num_frames(self) -> int:
        """Number of frames (= packets) in the file."""
        return int(self._packet_pts.size)

    @property
    def width(self) -> int:
        return int(self._stream.codec_context.width)

    @property
    def height(self) -> int:
        return int(self._stream.codec_context.height)

    def frame(self, index: int) -> np.ndarray:
        """The frame at `index` (0-based, presentation order) in `pixel_format`."""
        if not 0 <= index < self.num_frames:
            raise IndexError(f"frame {index} is out of range for {self.path} ({self.num_frames} frames)")
        key = int(self.keyframe_indices[np.searchsorted(self.keyframe_indices, index, side="right") - 1])
        if self._cursor is None or not key <= self._cursor_next <= index:
            self._cursor = self._decode_from(key)
            self._cursor_next = key
        for i, vframe in self._cursor:
            self._cursor_next = i + 1
            if i == index:
                return self._convert(vframe)
        self._cursor = None
        raise VideoFormatError(f"{self.path}: the stream ended before frame {index}")

    def frames(self, start_index: int = 0, stop_index: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """(index, frame) for start_index <= index < stop_index (default: to the end), decoded in one pass."""
        stop = self.num_frames if stop_index is None else stop_index
        if not 0 <= start_index <= stop <= self.num_frames:
            raise IndexError(f"frame range [{start_index}, {stop}) is invalid for {self.num_frames} frames")
        for index in range(start_index, stop):
            yield index, self.frame(index)

    def close(self) -> None:
        self._cursor = None
        self._container.close()

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _decode_from(self, key: int) -> Iterator[tuple[int, av.VideoFrame]]:
        """Seek to keyframe `key` (a frame index) and yield (index, frame) from there to the end."""
        self._container.seek(int(self._packet_pts[key]), stream=self._stream, backward=True)
        index = key
        first = True
        for packet in self._container.demux(self._stream):
            if first and packet.size:
                first = False
                if packet.pts != self._packet_pts[key]:
                    raise VideoFormatError(
                        f"{self.path}: seeking to keyframe {key} (pts {self._packet_pts[key]}) "
                        f"landed on pts {packet.pts}"
                    )
            for vframe in self._stream.codec_context.decode(packet):
                if not self._reorders and vframe.pts != self._packet_pts[index]:
                    raise VideoFormatError(
                        f"{self.path}: decoded frame {index} has pts {vframe.pts}, expected "
                        f"{self._packet_pts[index]} (frames lost in decoding?)"
                    )
                yield index, vframe
                index += 1

    def _convert(self, vframe: av.VideoFrame) -> np.ndarray:
        return vframe.to_ndarray(format=self.pixel_format)


def nv12_frame_md5s(path: Path) -> list[str]:
    """MD5 hex digest of each frame's packed NV12 bytes, in order (as `ffmpeg -pix_fmt nv12 -f framehash`)."""
    with VideoReader(path, pixel_format="nv12") as reader:
        return [hashlib.md5(frame.tobytes()).hexdigest() for _, frame in reader.frames()]
