"""Depth and dynamic mask of one sample frame in one rectified camera, from the accumulated world points.

`label_depth`: the static points of the window scans, projected (`zbuffer.project`) -> nearest depth ->
see-through test and edge ring -> surface average -> optional one-pixel hole filling; then the dynamic mask
(`dilated_mask` of the projected dynamic points of the scans nearest the sample, dilated by an angle: the LiDAR's
scan lines are a few pixels apart and the object moved between the scans and the frame) and any extra mask clear
their pixels. Removing moving points from the
LiDAR alone is not enough: the background would show through where the object is, so the image needs the mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from pipeline.camera_geometry import RectifiedCamera
from stages.ground_truth import zbuffer


@dataclass(frozen=True)
class ProjectionRule:
    """The projection settings (GroundTruthParams' `project` and `dynamic` groups)."""

    min_depth_m: float
    max_depth_m: float
    visibility_radius_deg: float
    visibility_radius_m: float
    visibility_rel: float
    surface_band_rel: float
    fill_holes: bool
    edge_rel: float
    mask_dilate_deg: float


@dataclass(frozen=True)
class FrameDepth:
    """depth_m (H,W) float32 (NaN = none); dynamic_mask (H,W) bool; hidden_px: pixels rejected as seen through."""

    depth_m: np.ndarray
    dynamic_mask: np.ndarray
    hidden_px: int


def dilated_mask(pixels: np.ndarray, cam: RectifiedCamera, dilate_deg: float) -> np.ndarray:
    """(H,W) bool: the linear pixel indices `pixels` (>= 0), dilated by dilate_deg through the focal length."""
    h, w = cam.height, cam.width
    mask = np.zeros(h * w, bool)
    mask[pixels] = True
    mask2 = mask.reshape(h, w)
    radius_px = np.deg2rad(dilate_deg) * cam.K[0, 0]
    if radius_px <= 0 or not mask2.any():
        return mask2
    return np.asarray(ndimage.distance_transform_edt(~mask2) <= radius_px)


def label_depth(pix: np.ndarray, z: np.ndarray, dyn_mask: np.ndarray, cam: RectifiedCamera,
                rule: ProjectionRule) -> FrameDepth:
    """Depth of the sample (module docstring) from the projected static points (pix (N,) int64, -1 = not used;
    z (N,) float32, `zbuffer.project`); `dyn_mask` (H,W) bool clears depth (dynamic objects, extra masks)."""
    h, w = cam.height, cam.width
    zmin = zbuffer.nearest_depth(pix, z, w, h)
    f_px = float(cam.K[0, 0])
    max_radius = max(1, int(round(np.deg2rad(rule.visibility_radius_deg) * f_px)))
    hidden = zbuffer.see_through(zmin, max_radius, f_px * rule.visibility_radius_m, rule.visibility_rel)
    keep = np.isfinite(zmin) & ~hidden
    if rule.edge_rel > 0:
        keep &= ~zbuffer.near_side_of_edges(zmin, rule.edge_rel)
    depth, _ = zbuffer.surface_depth(pix, z, zmin, keep, rule.surface_band_rel)
    if rule.fill_holes:
        depth = zbuffer.fill_holes(depth, rule.surface_band_rel)
    depth = np.where(dyn_mask | ~np.isfinite(depth), np.float32(np.nan), depth).astype(np.float32)
    return FrameDepth(depth, dyn_mask, int(hidden.sum()))
