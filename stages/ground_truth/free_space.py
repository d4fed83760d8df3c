"""Dynamic points by free-space carving: a point that another scan's LiDAR saw through was not there then.

For a query point X (world) and a neighbour scan k: X is expressed in the LiDAR frame of the column that would
have measured it (the column's own pose: start from the previous point's column, look the pixel up, take that
column's pose, look up again), its direction from that pixel's beam origin (the XYZ lookup table's offset: a
point is offset + range * direction, 30-80 mm from the sensor origin on real Ouster sensors) gives the pixel
(beam by elevation, column by azimuth, staggered layout), and the scan's measured range there is compared with
X's range from the beam origin. A measured range beyond |X| + margin means the beam
passed through X: a vote "X moved". Measured ranges are min-filtered over the 3x3 destaggered neighbourhood
first, so that a beam grazing an edge or the ground next to X does not vote; pixels with no return count as
infinitely far (a beam into the sky passed through X too). A static point keeps getting hit where it is (no
vote); a moving car's points lie where later and earlier beams find free space.

Why our own and not `dufomap` (BSD-3, pip): measured on synthetic scans it removes 72-75 % of the dynamic points
at 0.1-0.2 m voxels (GT_NOTES B), short of the 95 % the ground truth needs; the range-image test uses the
sensor's exact beam angles and column times and needs no voxel map. The count is `tests/stages/ground_truth`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange
from scipy import ndimage


@dataclass(frozen=True)
class BeamGrid:
    """The sensor's beams in its own frame: elevation per row and azimuth per pixel of the staggered image.

    row_elevation_rad (H,) float64; azimuth of pixel (h, w) = az0_rad[h] + w * daz_rad (mod 2 pi), daz_rad
    signed; pixel_shift_by_row (H,) int64 (destaggering rolls row h by shift[h]); offset_m (H,W,3) float64 the
    beam origin of each pixel (sensor frame, staggered).
    """

    row_elevation_rad: np.ndarray
    az0_rad: np.ndarray
    daz_rad: float
    pixel_shift_by_row: np.ndarray
    offset_m: np.ndarray

    @classmethod
    def from_directions(cls, direction: np.ndarray, pixel_shift_by_row: np.ndarray,
                        offset_m: np.ndarray | None = None) -> BeamGrid:
        """From the (H,W,3) unit beam directions and beam origins of the sensor's XYZ lookup table (staggered
        layout; offset_m None: every beam starts at the sensor origin)."""
        d = np.asarray(direction, np.float64)
        el = np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1]))
        az = np.arctan2(d[..., 1], d[..., 0])
        step = np.angle(np.exp(1j * np.diff(az, axis=1)))
        daz = float(np.median(step))
        offset = np.zeros(d.shape) if offset_m is None else np.ascontiguousarray(offset_m, np.float64)
        return cls(np.median(el, axis=1), az[:, 0].copy(), daz, np.asarray(pixel_shift_by_row, np.int64), offset)

    def lookup(self, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,3) directions in the sensor frame -> row (N,) and column (N,) int64 (-1 outside the beams)."""
        el = np.arctan2(direction[:, 2], np.hypot(direction[:, 0], direction[:, 1]))
        az = np.arctan2(direction[:, 1], direction[:, 0])
        return _lookup(el, az, self.row_elevation_rad, self.az0_rad, self.daz_rad)


def min_filtered_range(range_m: np.ndarray, pixel_shift_by_row: np.ndarray) -> np.ndarray:
    """(H,W) staggered measured ranges (inf = no return) -> their 3x3 minimum over the destaggered image."""
    h, w = range_m.shape
    cols = (np.arange(w)[None, :] + pixel_shift_by_row[:, None]) % w
    rows = np.arange(h)[:, None]
    destaggered = np.empty_like(range_m)
    destaggered[rows, cols] = range_m
    filtered = ndimage.minimum_filter(destaggered, size=3, mode=("nearest", "wrap"))
    return np.ascontiguousarray(filtered[rows, cols])


@njit(cache=True)
def _row_of(el: float, sorted_el: np.ndarray, order: np.ndarray) -> int:
    """Nearest beam row to elevation el (sorted_el = the row elevations ascending, order their rows), -1 when el
    lies more than half a mean spacing outside the beams."""
    n = order.size
    j = np.searchsorted(sorted_el, el)
    best = -1
    best_d = np.inf
    for c in (j - 1, j):
        if 0 <= c < n:
            d = abs(sorted_el[c] - el)
            if d < best_d:
                best_d = d
                best = order[c]
    half = (sorted_el[n - 1] - sorted_el[0]) / max(n - 1, 1) * 0.5
    if el < sorted_el[0] - half or el > sorted_el[n - 1] + half:
        return -1
    return best


@njit(cache=True)
def _col_of(az: float, az0: float, daz: float, width: int) -> int:
    k = (az - az0) / daz
    c = int(np.floor(k + 0.5)) % width
    return c + width if c < 0 else c


@njit(cache=True)
def _lookup(el: np.ndarray, az: np.ndarray, rows_el: np.ndarray, az0: np.ndarray,
            daz: float) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(rows_el)
    sorted_el = rows_el[order]
    width = int(round(2 * np.pi / abs(daz)))
    n = el.size
    row = np.full(n, -1, np.int64)
    col = np.full(n, -1, np.int64)
    for i in range(n):
        h = _row_of(el[i], sorted_el, order)
        if h >= 0:
            row[i] = h
            col[i] = _col_of(az[i], az0[h], daz, width)
    return row, col


BLOCK = 256  # points per parallel task: a task walks its points in order, starting each lookup at the last column


@njit(cache=True, parallel=True)
def free_votes(points: np.ndarray, origin: np.ndarray, lidar_R_world: np.ndarray, range_min: np.ndarray,
               rows_el: np.ndarray, az0: np.ndarray, daz: float, offset: np.ndarray, margin_m: float,
               margin_rel: float, votes: np.ndarray) -> None:
    """Add 1 to votes[i] for every point i (N,3 float32 world) that the neighbour scan saw through.

    origin (W,3) world position of each column's LiDAR; lidar_R_world (W,3,3) world -> LiDAR rotation per column;
    range_min (H,W) float32 the scan's min-filtered measured ranges from the beam origins (inf = no return);
    offset (H,W,3) float64 the beam origins (`BeamGrid.offset_m`). The pixel search starts at the previous
    point's pixel (points come in pixel order) and stops when the pixel repeats (at most 4 lookups)."""
    order = np.argsort(rows_el)
    sorted_el = rows_el[order]
    height, width = range_min.shape
    n = points.shape[0]
    for b in prange((n + BLOCK - 1) // BLOCK):
        c = width // 2
        h = height // 2
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            row = -1
            converged = False
            d0 = d1 = d2 = 0.0
            for _ in range(4):
                x = points[i, 0] - origin[c, 0]
                y = points[i, 1] - origin[c, 1]
                z = points[i, 2] - origin[c, 2]
                d0 = lidar_R_world[c, 0, 0] * x + lidar_R_world[c, 0, 1] * y + lidar_R_world[c, 0, 2] * z
                d1 = lidar_R_world[c, 1, 0] * x + lidar_R_world[c, 1, 1] * y + lidar_R_world[c, 1, 2] * z
                d2 = lidar_R_world[c, 2, 0] * x + lidar_R_world[c, 2, 1] * y + lidar_R_world[c, 2, 2] * z
                d0 -= offset[h, c, 0]
                d1 -= offset[h, c, 1]
                d2 -= offset[h, c, 2]
                row = _row_of(np.arctan2(d2, np.hypot(d0, d1)), sorted_el, order)
                if row < 0:
                    break
                c_new = _col_of(np.arctan2(d1, d0), az0[row], daz, width)
                if c_new == c and row == h:
                    converged = True
                    break
                c = c_new
                h = row
            if not converged:
                continue
            r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if range_min[h, c] > r + margin_m + margin_rel * r:
                votes[i] += 1
