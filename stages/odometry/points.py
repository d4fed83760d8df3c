"""LiDAR points of one scan: XYZ from the decoded ranges with ouster-sdk's lookup table, and per-point times.

Frames: points are in the Ouster *sensor* frame, the frame `ouster.sdk.core.XYZLut(info, use_extrinsics=False)`
returns and the one the rig's `body_T_sensor` of the LiDAR refers to. Layout: decoded range images are STAGGERED
(`stages.decode.api.LidarScan`): column v of every row fired at the column's time `t_ns[v]`. A DESTAGGERED image
(`ouster.sdk.core.destagger`) rolls row u by `pixel_shift_by_row[u]`, so its pixel (u, v) fired at column
`(v - shift[u]) mod W` (`pixel_column`). Times are the clock_sync per-column main times (int64 ns; pre-lock
columns are negative, before main second 0: which columns have a time is clock_sync's `mapped` mask).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from pipeline.errors import ConfigError

Layout = Literal["staggered", "destaggered"]


@dataclass(frozen=True)
class ScanGeometry:
    """The sensor's lookup table: xyz = offset_m + range_m * direction (both (H,W,3) float64, staggered)."""

    direction: np.ndarray
    offset_m: np.ndarray
    pixel_shift_by_row: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the range image."""
        return int(self.direction.shape[0]), int(self.direction.shape[1])

    @classmethod
    def from_sensor_info(cls, info: Any) -> ScanGeometry:
        """From an `ouster.sdk.core.SensorInfo` (the sensor's own metadata JSON)."""
        from ouster.sdk import core

        h, w = info.format.pixels_per_column, info.format.columns_per_frame
        lut = core.XYZLut(info, use_extrinsics=False)
        # the LUT is affine in range: evaluate it at 1 m and 2 m (a zero range gives 0, not the offset)
        xyz1 = np.asarray(lut(np.full((h, w), 1000, np.uint32)), np.float64).reshape(h, w, 3)
        xyz2 = np.asarray(lut(np.full((h, w), 2000, np.uint32)), np.float64).reshape(h, w, 3)
        return cls(direction=xyz2 - xyz1, offset_m=2.0 * xyz1 - xyz2,
                   pixel_shift_by_row=np.asarray(info.format.pixel_shift_by_row, np.int64))

    def xyz(self, range_mm: np.ndarray) -> np.ndarray:
        """(H,W) staggered ranges (mm, any integer dtype) -> (H,W,3) float64 sensor-frame points (m)."""
        return self.offset_m + (range_mm.astype(np.float64) * 1e-3)[..., None] * self.direction


def pixel_column(shape: tuple[int, int], shift: np.ndarray, layout: Layout) -> np.ndarray:
    """(H,W) int64: the measurement column (index into the per-column times) of every pixel of `layout`."""
    h, w = shape
    v = np.broadcast_to(np.arange(w, dtype=np.int64), (h, w))
    if layout == "staggered":
        return np.array(v)
    if layout == "destaggered":
        return np.asarray((v - shift[:h, None]) % w)
    raise ConfigError(f"unknown range-image layout {layout!r}; use 'staggered' or 'destaggered'")


@dataclass(frozen=True)
class ScanPoints:
    """The usable returns of one scan.

    xyz (N,3) float64 m, sensor frame; t_ns (N,) int64 main ns; pixel (N,) int64 flat index into the (H,W)
    staggered image; t_ref_ns: the scan's deskew reference time (its latest point time, as kiss-icp and rko-lio
    deskew to); counts: dropped pixels by reason (zero_return, no_time, min_range, max_range)."""

    scan: int
    xyz: np.ndarray
    t_ns: np.ndarray
    pixel: np.ndarray
    shape: tuple[int, int]
    counts: dict[str, int]

    @property
    def t_ref_ns(self) -> int:
        """Deskew reference time: the latest point time (int64 main ns)."""
        return int(self.t_ns.max())

    @property
    def t_start_ns(self) -> int:
        """Earliest point time (int64 main ns)."""
        return int(self.t_ns.min())


def scan_points(scan: int, range_mm: np.ndarray, column_t_ns: np.ndarray, geometry: ScanGeometry,
                min_range_m: float, max_range_m: float, layout: Layout = "staggered",
                column_mapped: np.ndarray | None = None) -> ScanPoints:
    """The usable points of one scan.

    range_mm (H,W) uint32 (0 = no return) in `layout`; column_t_ns (W,) int64 main ns per measurement column;
    column_mapped (W,) bool: the column has a main time (clock_sync's `LidarColumnTimes.mapped`: pre-lock
    columns have negative times, so the sign does not tell; None = `column_t_ns >= 0`, the older outputs'
    convention of -1 for no time). Zero returns are dropped first, then pixels without a time, then ranges
    outside [min_range_m, max_range_m]."""
    h, w = geometry.shape
    mapped = column_t_ns >= 0 if column_mapped is None else np.asarray(column_mapped, bool)
    if range_mm.shape != (h, w) or column_t_ns.shape != (w,) or mapped.shape != (w,):
        raise ConfigError(f"scan {scan}: range image {range_mm.shape} / column times {column_t_ns.shape} do "
                          f"not match the sensor metadata ({h}, {w}); decode with the sensor's metadata")
    col = pixel_column((h, w), geometry.pixel_shift_by_row, layout)
    if layout == "destaggered":  # bring the image to the staggered layout the LUT is in
        stag = np.empty_like(range_mm)
        stag[np.arange(h)[:, None], col] = range_mm
        range_mm, col = stag, pixel_column((h, w), geometry.pixel_shift_by_row, "staggered")
    r = range_mm.reshape(-1)
    t = column_t_ns[col.reshape(-1)]
    counts = {}
    keep = r > 0
    counts["zero_return"] = int((~keep).sum())
    timed = keep & mapped[col.reshape(-1)]
    counts["no_time"] = int((keep & ~timed).sum())
    rm = r.astype(np.float64) * 1e-3
    near = timed & (rm < min_range_m)
    far = timed & (rm > max_range_m)
    counts["min_range"], counts["max_range"] = int(near.sum()), int(far.sum())
    idx = np.flatnonzero(timed & ~near & ~far)
    xyz = geometry.offset_m.reshape(-1, 3)[idx] + rm[idx, None] * geometry.direction.reshape(-1, 3)[idx]
    return ScanPoints(scan=int(scan), xyz=xyz, t_ns=t[idx].astype(np.int64), pixel=idx.astype(np.int64),
                      shape=(h, w), counts=counts)
