"""Projection of accumulated points into a rectified camera: z-buffer, see-through test, surface averaging.

All images are (H, W) float32 z-depth in metres in the rectified camera (x right, y down, z forward; pixel
centres at integer coordinates), `inf` where no point landed. A point lands on the pixel whose centre is nearest
its projection (rounding, not the reference's truncation).

1. `project` transforms (N,3) world points into the camera and gives each its pixel (or -1) and z;
2. `nearest_depth` is the plain min-z z-buffer;
3. `see_through` rejects pixels whose nearest point lies behind a nearer surface on two opposite sides (above
   and below in the same column, or left and right in the same row, within a radius that shrinks with depth): a
   far surface seen through the gaps between the scan lines of a near one. A depth edge (nearer points on one side
   only) and the ground (nearer below, farther above) pass;
4. `surface_depth` averages, per kept pixel, the points within `band_rel` behind the nearest one (the LiDAR's
   range noise and the pixel's own footprint averaged, not the minimum of the noise);
5. `fill_holes` gives a one-pixel hole the mean of its 8 neighbours when at least 6 are valid and they lie on
   one surface (max/min within 1 + band_rel).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True)
def project(points: np.ndarray, cam_T_world: np.ndarray, K: np.ndarray, width: int, height: int,
            min_z: float, max_z: float, truncate: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(N,3) float32 world points -> pixel (N,) int64 linear index v*W+u (-1: outside, or z out of range), z (N,)
    float32 metres in the camera. Pixel coordinates are rounded, or truncated toward zero with `truncate` (the
    reference's `.long()`, REFERENCE_PIPELINE 4.4)."""
    n = points.shape[0]
    pix = np.full(n, -1, np.int64)
    z_out = np.zeros(n, np.float32)
    for i in prange(n):
        x, y, z = float(points[i, 0]), float(points[i, 1]), float(points[i, 2])
        cx = cam_T_world[0, 0] * x + cam_T_world[0, 1] * y + cam_T_world[0, 2] * z + cam_T_world[0, 3]
        cy = cam_T_world[1, 0] * x + cam_T_world[1, 1] * y + cam_T_world[1, 2] * z + cam_T_world[1, 3]
        cz = cam_T_world[2, 0] * x + cam_T_world[2, 1] * y + cam_T_world[2, 2] * z + cam_T_world[2, 3]
        if cz < min_z or cz > max_z:
            continue
        fu = K[0, 0] * cx / cz + K[0, 1] * cy / cz + K[0, 2]
        fv = K[1, 1] * cy / cz + K[1, 2]
        u = np.trunc(fu) if truncate else np.floor(fu + 0.5)
        v = np.trunc(fv) if truncate else np.floor(fv + 0.5)
        if u < 0 or v < 0 or u >= width or v >= height:
            continue
        pix[i] = int(v) * width + int(u)
        z_out[i] = cz
    return pix, z_out


@njit(cache=True)
def nearest_depth(pix: np.ndarray, z: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H,W) float32 min z per pixel (inf: no point)."""
    out = np.full(height * width, np.inf, np.float32)
    for i in range(pix.size):
        p = pix[i]
        if p >= 0 and z[i] < out[p]:
            out[p] = z[i]
    return out.reshape(height, width)


@njit(cache=True, parallel=True)
def see_through(zmin: np.ndarray, max_radius_px: int, radius_px_m: float, rel: float) -> np.ndarray:
    """(H,W) bool: pixels whose nearest point is hidden by a nearer surface on two opposite sides: within r
    pixels above and below in the same column, or left and right in the same row.

    r = min(max_radius_px, radius_px_m / z) pixels, at least 1, for a pixel at depth z (radius_px_m = focal length
    (px) times the metric radius of the test). A neighbour is nearer when its depth is below (1 - rel) z. Same row
    and column only: the ground (nearer below, farther above, equal beside) and slanted walls pass."""
    h, w = zmin.shape
    hidden = np.zeros((h, w), np.bool_)
    for v in prange(h):
        for u in range(w):
            z = zmin[v, u]
            if not np.isfinite(z):
                continue
            r = min(max_radius_px, max(1, int(radius_px_m / z + 0.5)))
            front = z * (1.0 - rel)
            up = down = left = right = False
            for d in range(1, r + 1):
                up = up or (v - d >= 0 and zmin[v - d, u] < front)
                down = down or (v + d < h and zmin[v + d, u] < front)
                left = left or (u - d >= 0 and zmin[v, u - d] < front)
                right = right or (u + d < w and zmin[v, u + d] < front)
            hidden[v, u] = (up and down) or (left and right)
    return hidden


@njit(cache=True)
def surface_depth(pix: np.ndarray, z: np.ndarray, zmin: np.ndarray, keep: np.ndarray,
                  band_rel: float) -> tuple[np.ndarray, np.ndarray]:
    """(H,W) float32 mean z of the points within band_rel behind each kept pixel's nearest one (inf elsewhere),
    and (H,W) int32 the number of points averaged."""
    h, w = zmin.shape
    total = np.zeros(h * w, np.float64)
    count = np.zeros(h * w, np.int32)
    flat_min = zmin.ravel()
    flat_keep = keep.ravel()
    for i in range(pix.size):
        p = pix[i]
        if p >= 0 and flat_keep[p] and z[i] <= flat_min[p] * (1.0 + band_rel):
            total[p] += z[i]
            count[p] += 1
    out = np.full(h * w, np.inf, np.float32)
    for p in range(h * w):
        if count[p] > 0:
            out[p] = total[p] / count[p]
    return out.reshape(h, w), count.reshape(h, w)


@njit(cache=True)
def fill_holes(depth: np.ndarray, band_rel: float, min_neighbours: int = 6) -> np.ndarray:
    """(H,W) float32 copy of `depth` with single-pixel holes on one surface filled by their neighbours' mean."""
    h, w = depth.shape
    out = depth.copy()
    for v in range(1, h - 1):
        for u in range(1, w - 1):
            if np.isfinite(depth[v, u]):
                continue
            n = 0
            s = 0.0
            lo = np.inf
            hi = 0.0
            for dv in range(-1, 2):
                for du in range(-1, 2):
                    d = depth[v + dv, u + du]
                    if np.isfinite(d):
                        n += 1
                        s += d
                        lo = min(lo, d)
                        hi = max(hi, d)
            if n >= min_neighbours and hi <= lo * (1.0 + band_rel):
                out[v, u] = s / n
    return out


@njit(cache=True)
def near_side_of_edges(zmin: np.ndarray, rel: float) -> np.ndarray:
    """(H,W) bool: pixels of the nearest-depth image with a 4-neighbour farther by more than `rel` of their depth,
    the outermost ring of a near object. A point counts for the pixel its projection rounds into, so such an
    edge pixel often holds foreground points while its centre sees the background. Tested on the nearest depth
    before the see-through test, while the background behind the edge is still there."""
    h, w = zmin.shape
    out = np.zeros((h, w), np.bool_)
    for v in range(h):
        for u in range(w):
            d = zmin[v, u]
            if not np.isfinite(d):
                continue
            far = d * (1.0 + rel)
            for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                vv, uu = v + dv, u + du
                if 0 <= vv < h and 0 <= uu < w and np.isfinite(zmin[vv, uu]) and zmin[vv, uu] > far:
                    out[v, u] = True
                    break
    return out
