"""Looking at the representation: an MP4 preview of the bank at the left RGB rate, and a QA figure.

Colour: channel c of the tone-mapped bank (tau 8 / 18 / 44 ms by default) drives red / green / blue, with 0 at
mid-grey and +-`preview_range` (normalised units) at full scale: ON activity is bright, OFF activity dark,
and the hue tells the time scale (fast edges red, slow trails blue).

- `PreviewWriter`: H.264 (libx264 ultrafast, yuv420p, CRF 23; frame sizes padded to even) at the RGB camera's rate, one
  frame per left RGB frame (mid-exposure time), up to `preview_max_frames`;
- `qa_figure`: for a few sample times, the three channels (signed colour map) beside the RGB frame paired with
  the sample (raw, distorted: as decoded).
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np

from stages.events.filter_bank import tone_map_f32


@nb.njit(cache=True, boundscheck=False, nogil=True)
def _colourise(frame: np.ndarray, scale: float, out: np.ndarray) -> None:
    c_n = frame.shape[0]
    for j in range(frame.shape[1]):
        for k in range(3):
            v = 127.5 + scale * frame[min(k, c_n - 1), j]
            out[j, k] = 0 if v < 0 else (255 if v > 255 else np.uint8(v))


def colourise(frame: np.ndarray, value_range: float) -> np.ndarray:
    """(C, H, W) tone-mapped bank (float16/32) -> (H, W, 3) uint8: channels 0..2 as R, G, B (module docstring);
    with fewer than 3 channels the last one repeats."""
    c, h, w = frame.shape
    out = np.empty((h * w, 3), dtype=np.uint8)
    _colourise(np.ascontiguousarray(frame, dtype=np.float32).reshape(c, h * w), 127.5 / value_range, out)
    return out.reshape(h, w, 3)


class PreviewWriter:
    """MP4 preview writer (`camera_run.FrameSink.preview` calls `preview`); `close` finishes the file."""

    def __init__(self, path: Path, rate_hz: float, gamma: tuple[float, ...], norm: tuple[float, ...],
                 value_range: float, max_frames: int) -> None:
        import av

        self.path, self.gamma, self.norm, self.value_range = path, gamma, norm, value_range
        self.max_frames = max_frames
        self.frames = 0
        self._container: Any = av.open(str(path), mode="w", format="mp4")
        rate = Fraction(rate_hz).limit_denominator(1001)
        self._stream: Any = self._container.add_stream("libx264", rate=rate)
        self._stream.pix_fmt = "yuv420p"
        self._stream.options = {"crf": "23", "preset": "ultrafast"}
        self._size: tuple[int, int] | None = None

    def preview(self, index: int, t_ns: int, z: np.ndarray) -> None:
        """Encode the (C, H, W) float64 bank readout `z` as the next frame."""
        import av

        if self.frames >= self.max_frames:
            return
        frame, _ = tone_map_f32(z, self.gamma, self.norm)
        rgb = colourise(frame, self.value_range)
        h, w = rgb.shape[:2]
        if self._size is None:
            self._size = (w + w % 2, h + h % 2)
            self._stream.width, self._stream.height = self._size
        if rgb.shape[1] != self._size[0] or rgb.shape[0] != self._size[1]:
            pad = np.full((self._size[1], self._size[0], 3), 128, dtype=np.uint8)
            pad[:h, :w] = rgb
            rgb = pad
        video_frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
        video_frame.pts = self.frames
        for packet in self._stream.encode(video_frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        """Flush the encoder and close the file."""
        if self._size is not None:
            for packet in self._stream.encode(None):
                self._container.mux(packet)
        self._container.close()


def qa_figure(path: Path, camera: str, frames: list[np.ndarray], times_ns: list[int],
              rgb: list[np.ndarray | None], tau_ms: tuple[float, ...], value_range: float) -> None:
    """A PNG: one row per sample time, the bank channels (signed, coolwarm) and the paired RGB frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = max(len(frames), 1)
    cols = (frames[0].shape[0] if frames else 3) + 1
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.5 * rows), squeeze=False)
    for r, (frame, t_ns, image) in enumerate(zip(frames, times_ns, rgb)):
        for c in range(frame.shape[0]):
            ax = axes[r, c]
            im = ax.imshow(frame[c].astype(np.float32), cmap="coolwarm", vmin=-value_range, vmax=value_range)
            ax.set_title(f"tau {tau_ms[c]:g} ms, t = {t_ns / 1e9:.3f} s", fontsize=8)
            ax.axis("off")
        ax = axes[r, cols - 1]
        if image is not None:
            ax.imshow(image)
            ax.set_title("left RGB (raw)", fontsize=8)
        else:
            ax.text(0.5, 0.5, "no RGB frame", ha="center", va="center")
        ax.axis("off")
    if frames:
        fig.colorbar(im, ax=axes[:, : cols - 1].ravel().tolist(), shrink=0.6, label="normalised bank")
    fig.suptitle(f"{camera}: filter bank at sample times")
    fig.savefig(path, dpi=80)
    plt.close(fig)
