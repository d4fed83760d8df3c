"""HEVC encoder for simulated cameras, shaped like ffmpeg_image_transport's FFMPEGPacket stream.

A raw PyAV libx265 CodecContext (no container): yuv420p, a keyframe (IDR) every `gop` frames and only
there (no scene cuts), no B-frames, zero-latency tuning (one packet out per frame in), Annex-B packets
with VPS/SPS/PPS repeated in-band on every keyframe, and pts = frame index. x265 runs single-threaded
(pools=none, frame-threads=1) so that the same frames always give byte-identical packets.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from fractions import Fraction

import av
import numpy as np

logger = logging.getLogger(__name__)

FFMPEG_ENCODING = "hevc;yuv420p;bgr8;bgr8"
"""FFMPEGPacket.encoding for colour cameras: "codec;av_source_pix_fmt;cv_bridge_target_fmt;ros_encoding"
(the newer ffmpeg_image_transport form). Decoders take the first token as the codec."""

FFMPEG_ENCODING_MONO = "hevc;yuv420p;mono8;mono8"
"""FFMPEGPacket.encoding for grey (e.g. thermal) cameras, same format as `FFMPEG_ENCODING`."""


@dataclass(frozen=True)
class HevcPacket:
    """One encoded frame: Annex-B `data`, `pts` = frame index, `is_keyframe` (FFMPEGPacket.flags bit 0)."""

    data: bytes
    pts: int
    is_keyframe: bool


class HevcEncoder:
    """libx265 encoder for (H, W, 3) uint8 RGB or (H, W) grey frames of a fixed size.

    Rate control is constant quality `crf` (x265 CRF, lower = better) unless `bit_rate_bps` is given,
    which switches to average bit rate. `frame_rate` only sets the codec time base (x265's rate-control
    model); packet pts count frames.
    """

    def __init__(
        self,
        width: int,
        height: int,
        gop: int = 15,
        crf: float = 23.0,
        bit_rate_bps: int | None = None,
        preset: str = "ultrafast",
        frame_rate: Fraction = Fraction(30),
    ) -> None:
        if width <= 0 or height <= 0 or width % 2 or height % 2:
            raise ValueError(f"frame size {width}x{height} px: yuv420p needs positive even width and height")
        if gop < 1:
            raise ValueError(f"gop {gop} must be >= 1 (frames between keyframes)")
        self.width = int(width)
        self.height = int(height)
        self.gop = int(gop)
        x265_params = [
            "pools=none",
            "frame-threads=1",
            f"keyint={self.gop}",
            f"min-keyint={self.gop}",
            "scenecut=0",
            "open-gop=0",
            "bframes=0",
            "rc-lookahead=0",
            "repeat-headers=1",
            "annexb=1",
            "log-level=error",
        ]
        options = {"preset": preset, "tune": "zerolatency", "x265-params": ":".join(x265_params)}
        ctx = av.CodecContext.create("libx265", "w")
        ctx.width = self.width
        ctx.height = self.height
        ctx.pix_fmt = "yuv420p"
        ctx.time_base = 1 / Fraction(frame_rate)
        ctx.framerate = Fraction(frame_rate)
        ctx.gop_size = self.gop
        ctx.max_b_frames = 0
        if bit_rate_bps is None:
            options["crf"] = f"{crf:g}"
        else:
            ctx.bit_rate = int(bit_rate_bps)
        ctx.options = options
        self._ctx = ctx
        self._n_frames = 0

    def encode(self, image: np.ndarray) -> list[HevcPacket]:
        """Packets for one frame: (H, W, 3) uint8 RGB, (H, W) uint8 grey, or (H, W) float grey in [0, 1].

        Float grey is scaled by 255, rounded and clipped to [0, 255]. Colour conversion to yuv420p is
        swscale's default (BT.601, limited range), which is what a default decoder converts back with.
        """
        frame = av.VideoFrame.from_ndarray(self._to_uint8(image), format=self._input_format(image))
        frame = frame.reformat(format="yuv420p")
        frame.pts = self._n_frames
        self._n_frames += 1
        return self._packets(self._ctx.encode(frame))

    def flush(self) -> list[HevcPacket]:
        """Drain the encoder at end of stream; the encoder cannot be used afterwards."""
        return self._packets(self._ctx.encode(None))

    def _input_format(self, image: np.ndarray) -> str:
        return "rgb24" if image.ndim == 3 else "gray"

    def _to_uint8(self, image: np.ndarray) -> np.ndarray:
        arr = np.asarray(image)
        size_ok = arr.shape[:2] == (self.height, self.width)
        if arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8 and size_ok:
            return np.ascontiguousarray(arr)
        if arr.ndim == 2 and size_ok and arr.dtype == np.uint8:
            return np.ascontiguousarray(arr)
        if arr.ndim == 2 and size_ok and np.issubdtype(arr.dtype, np.floating):
            return np.clip(np.rint(arr * 255.0), 0, 255).astype(np.uint8)
        raise ValueError(
            f"frame has shape {arr.shape} dtype {arr.dtype}; expected ({self.height}, {self.width}, 3) "
            f"uint8 RGB or ({self.height}, {self.width}) uint8 / float grey in [0, 1]"
        )

    @staticmethod
    def _packets(packets: list[av.Packet]) -> list[HevcPacket]:
        out = []
        for p in packets:
            if p.pts is None:
                raise RuntimeError("libx265 returned a packet without pts; the PyAV/FFmpeg build is unusable")
            out.append(HevcPacket(data=bytes(p), pts=int(p.pts), is_keyframe=bool(p.is_keyframe)))
        return out
