"""Background-activity filter (Delbruck 2008, "Frame-free dynamic digital vision"), as the paper cites it.

The exact rule, for an event e = (t, pixel, polarity) processed in stream order:

- e survives iff some *other* pixel of the ``window_px x window_px`` square centred on e's pixel (3x3 by
  default: the 8 neighbours) had an event at a time t' with ``t - t' <= window_ns`` (1 ms by default, inclusive);
- the pixel itself does not count (a hot or flickering pixel cannot support itself), and either polarity counts;
- every event, surviving or not, records its time at its pixel (Delbruck's timestamp map), so two isolated
  neighbours firing within the window support the later one;
- events with the same timestamp support each other only in stream order (the earlier row supports the later);
- pixels outside the image have never fired (no wrap-around), and events whose pixel is -1 (outside the image
  after rectification) are dropped before the filter and leave no trace;
- it runs on the rectified pixel grid by default, the paper's order ("after undistortion and rectification, we
  use a spatiotemporal filter to remove isolated events"); `denoise_space: sensor` runs it on raw sensor pixels.

Memory: one int64 timestamp per pixel of a padded (H + 2r) x (W + 2r) grid; no per-event state. The filter keeps
its map between calls, so a stream fed in chunks gives the same result as one call.
"""

from __future__ import annotations

import numba as nb
import numpy as np

NEVER_NS = -(1 << 62)  # "never fired": any t - NEVER_NS stays inside int64 for |t| < 2^62


@nb.njit(cache=True, boundscheck=False, nogil=True)
def _baf_3x3(t_ns: np.ndarray, pix: np.ndarray, last: np.ndarray, width: int, window_ns: int,
             keep: np.ndarray) -> None:
    s = width + 2
    for i in range(t_ns.size):
        p = pix[i]
        if p < 0:
            keep[i] = False
            continue
        j = (p // width + 1) * s + (p % width) + 1
        m = max(max(max(last[j - s - 1], last[j - s]), max(last[j - s + 1], last[j - 1])),
                max(max(last[j + 1], last[j + s - 1]), max(last[j + s], last[j + s + 1])))
        t = t_ns[i]
        keep[i] = t - m <= window_ns
        last[j] = t


@nb.njit(cache=True, boundscheck=False, nogil=True)
def _baf_square(t_ns: np.ndarray, pix: np.ndarray, last: np.ndarray, width: int, r: int, window_ns: int,
                keep: np.ndarray) -> None:
    s = width + 2 * r
    for i in range(t_ns.size):
        p = pix[i]
        if p < 0:
            keep[i] = False
            continue
        j = (p // width + r) * s + (p % width) + r
        m = NEVER_NS
        for dy in range(-r, r + 1):
            row = j + dy * s
            for dx in range(-r, r + 1):
                if dy != 0 or dx != 0:
                    m = max(m, last[row + dx])
        t = t_ns[i]
        keep[i] = t - m <= window_ns
        last[j] = t


class BackgroundActivityFilter:
    """The filter of the module docstring over a width x height pixel grid, fed in chunks.

    __call__(t_ns, pix): t_ns (N,) int64 main-clock ns, non-decreasing across calls; pix (N,) int32/int64 linear
    pixel index ``y * width + x`` or -1. Returns keep (N,) bool.
    """

    def __init__(self, width: int, height: int, window_px: int = 3, window_ns: int = 1_000_000) -> None:
        if window_px < 1 or window_px % 2 == 0:
            raise ValueError(f"window_px must be odd and >= 1, got {window_px}")
        self.width, self.height = int(width), int(height)
        self.radius = window_px // 2
        self.window_ns = int(window_ns)
        r = self.radius
        self.last = np.full((self.height + 2 * r) * (self.width + 2 * r), NEVER_NS, dtype=np.int64)

    @property
    def nbytes(self) -> int:
        """Bytes of state (bounded by the sensor size)."""
        return int(self.last.nbytes)

    def __call__(self, t_ns: np.ndarray, pix: np.ndarray) -> np.ndarray:
        t_ns = np.ascontiguousarray(t_ns, dtype=np.int64)
        pix = np.ascontiguousarray(pix)
        keep = np.empty(t_ns.size, dtype=np.bool_)
        if self.radius == 1:
            _baf_3x3(t_ns, pix, self.last, self.width, self.window_ns, keep)
        else:
            _baf_square(t_ns, pix, self.last, self.width, self.radius, self.window_ns, keep)
        return keep
