"""The model's inputs from each sensor's frames: square RGB and event images, the forward LiDAR range image.

Images (`SquareSampler`): the centred square of the *rectified* image (side = its shorter side), area-averaged to
`out_px` x `out_px`. Each output pixel is the mean of `ss` x `ss` bilinear samples (`ss` = ceil(side / out_px),
so the samples are at most one source pixel apart: an area filter, no aliasing), taken through the rectification
map in one pass for RGB (rectified ray -> plumb_bob distortion -> raw pixel, `pipeline.camera_geometry`) and
directly in the already rectified event frames. Rays that leave the raw image give 0. `K_out` is the square
image's pinhole (the rectified camera's, cropped and scaled) for probes that project into it.

LiDAR (`ForwardCrop`): the deskewed scan destaggered (row h rolled by the sensor's pixel_shift_by_row[h]), its
range from the LiDAR origin, and the `fov_deg` of columns centred on the body's forward (+x) direction, ordered
left to right as an image is (azimuth decreasing, +y first). The centre column and direction are measured from
the scans' own points (the circular mean azimuth of each column), so no convention of the sensor's column
numbering is assumed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from pipeline.camera_geometry import RectifiedCamera, distort_normalized


@dataclass(frozen=True)
class SquareSampler:
    """Samples the centred square of a (H, W[, C]) image onto (out_px, out_px); see the module docstring.

    coords: (2, out_px * ss, out_px * ss) float64 source (row, col) of each sample; inside: same shape, bool;
    K_out: (3, 3) float64 intrinsics of the output image in the rectified camera's frame."""

    coords: np.ndarray
    inside: np.ndarray
    ss: int
    out_px: int
    K_out: np.ndarray

    @classmethod
    def for_grid(cls, height: int, width: int, out_px: int, K: np.ndarray,
                 to_source: RectifiedCamera | None = None) -> SquareSampler:
        """The sampler of an image of (height, width) rectified pixels with intrinsics K; `to_source` maps the
        rectified pixels into that camera's raw image (RGB), None samples the rectified image itself (events)."""
        side = min(height, width)
        ss = max(1, math.ceil(side / out_px))
        n = out_px * ss
        x0, y0 = (width - side) / 2.0, (height - side) / 2.0
        centres = (np.arange(n) + 0.5) * (side / n) - 0.5
        v, u = np.meshgrid(y0 + centres, x0 + centres, indexing="ij")
        if to_source is None:
            coords = np.stack([v, u])
            src_h, src_w = height, width
        else:
            coords = _raw_coords(u, v, to_source)
            src_h, src_w = to_source.model.height, to_source.model.width
        inside = ((coords[0] >= -0.5) & (coords[0] <= src_h - 0.5) & (coords[1] >= -0.5)
                  & (coords[1] <= src_w - 0.5))
        scale = out_px / side
        K_out = np.array([[K[0, 0] * scale, 0.0, (K[0, 2] - x0 + 0.5) * scale - 0.5],
                          [0.0, K[1, 1] * scale, (K[1, 2] - y0 + 0.5) * scale - 0.5],
                          [0.0, 0.0, 1.0]])
        return cls(coords, inside, ss, out_px, K_out)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(H, W) or (H, W, C) image -> (out_px, out_px[, C]) float32 area-averaged square."""
        planes = image[..., None] if image.ndim == 2 else image
        out = np.empty((self.out_px, self.out_px, planes.shape[-1]), np.float32)
        for c in range(planes.shape[-1]):
            s = ndimage.map_coordinates(np.asarray(planes[..., c], np.float32), self.coords, order=1,
                                        mode="nearest")
            s = np.where(self.inside, s, 0.0)
            out[..., c] = s.reshape(self.out_px, self.ss, self.out_px, self.ss).mean(axis=(1, 3))
        return out[..., 0] if image.ndim == 2 else out


def _raw_coords(u: np.ndarray, v: np.ndarray, cam: RectifiedCamera) -> np.ndarray:
    """Rectified pixels (u, v) -> (2, ...) raw (row, col) through the inverse rectification and the lens."""
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ (cam.rect_R_cam.T @ np.linalg.inv(cam.K)).T
    z = np.where(rays[..., 2] > 1e-9, rays[..., 2], np.nan)
    x, y = rays[..., 0] / z, rays[..., 1] / z
    m = cam.model
    if cam.mode != "none":
        x, y = distort_normalized(x, y, m.distortion)
    rows = np.nan_to_num(m.fy * y + m.cy, nan=-1e9)
    cols = np.nan_to_num(m.fx * x + m.cx, nan=-1e9)
    return np.stack([rows, cols])


def destagger(image: np.ndarray, pixel_shift_by_row: np.ndarray) -> np.ndarray:
    """(H, W, ...) staggered -> destaggered: row h rolled right by pixel_shift_by_row[h] (ouster-sdk's rule)."""
    out = np.empty_like(image)
    for h, shift in enumerate(np.asarray(pixel_shift_by_row, np.int64)):
        out[h] = np.roll(image[h], int(shift), axis=0)
    return out


@dataclass(frozen=True)
class ForwardCrop:
    """Columns of the destaggered range image kept for the model: `columns` (Wc,) int64, left to right."""

    columns: np.ndarray

    @classmethod
    def measure(cls, xyz_lidar_m: list[np.ndarray], valid: list[np.ndarray], fov_deg: float) -> ForwardCrop:
        """From destaggered scans (each (H, W, 3) float, points relative to the LiDAR origin in body axes, and
        (H, W) bool): the circular-mean azimuth of each column, the column nearest azimuth 0 as the centre."""
        w = xyz_lidar_m[0].shape[1]
        sum_cos, sum_sin = np.zeros(w), np.zeros(w)
        for xyz, ok in zip(xyz_lidar_m, valid, strict=True):
            az = np.arctan2(xyz[..., 1], xyz[..., 0])
            sum_cos += np.where(ok, np.cos(az), 0.0).sum(axis=0)
            sum_sin += np.where(ok, np.sin(az), 0.0).sum(axis=0)
        seen = (sum_cos != 0) | (sum_sin != 0)
        if seen.sum() < 2:
            raise ValueError("no LiDAR returns to measure the column azimuths from")
        az_col = np.arctan2(sum_sin, sum_cos)
        centre = int(np.argmin(np.where(seen, np.abs(az_col), np.inf)))
        # direction of increasing azimuth along the columns, from the neighbours of the centre
        step = np.angle(np.exp(1j * (az_col[(centre + 1) % w] - az_col[(centre - 1) % w])))
        n = max(1, round(w * fov_deg / 360.0))
        offsets = np.arange(n) - n // 2
        order = -1 if step < 0 else 1  # left to right = azimuth decreasing
        columns = (centre - order * offsets) % w
        return cls(columns.astype(np.int64))

    def __call__(self, range_m: np.ndarray) -> np.ndarray:
        """(H, W) destaggered -> (H, Wc) range image of the kept columns."""
        return range_m[:, self.columns]
