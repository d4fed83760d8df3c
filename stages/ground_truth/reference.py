"""The reference method (the authors' `depth_gt` and `derive_flow.py`, REFERENCE_PIPELINE 4), on our scans.

For LiDAR scan r: the scans r-window..r+window (all points: the reference's only dynamic removal is a YOLO class
mask, which needs a model; an extra mask source stands in for it when given), each culled to the camera's view
at its own scan time; the voxel-consistency filter (a point survives when its voxel holds points of at least
`min_scans` distinct scans); projection into the camera at the scan's reference time with pixel coordinates
truncated; a min-z z-buffer without any visibility test; depth truncated to cm. The frame it is paired with is
the frame nearest the scan time. Flow is derived from that depth at integer pixels with the poses of scans r and
r + gap. Not reproduced: zero returns deskewed into phantom points (our deskewed scans never hold zero returns).
"""

from __future__ import annotations

import numpy as np

from pipeline.camera_geometry import RectifiedCamera
from stages.ground_truth import zbuffer

NEAR_Z_M = 0.2  # the reference's z > 0.2 m cut
FAR_Z_M = 200.0  # its max_range


def voxel_consistent(points: np.ndarray, scan_tag: np.ndarray, voxel_m: float, min_scans: int) -> np.ndarray:
    """(N,) bool: points whose voxel (floor(p / voxel_m)) holds points of at least `min_scans` distinct tags."""
    if points.shape[0] == 0:
        return np.zeros(0, bool)
    v = np.floor(points / voxel_m).astype(np.int64)
    v -= v.min(axis=0)
    dims = v.max(axis=0) + 1
    key = (v[:, 0] * dims[1] + v[:, 1]) * dims[2] + v[:, 2]
    n_tags = int(scan_tag.max()) + 1
    pairs = np.unique(key * n_tags + scan_tag)
    keys, n_scans = np.unique(pairs // n_tags, return_counts=True)
    return np.isin(key, keys[n_scans >= min_scans])


def reference_depth(scan_points: list[np.ndarray], scan_rect_T_world: list[np.ndarray], ref_rect_T_world: np.ndarray,
                    cam: RectifiedCamera, voxel_m: float, min_scans: int,
                    extra_mask: np.ndarray | None) -> np.ndarray:
    """(H,W) float32 depth (NaN = none) of the reference method, already truncated to whole cm.

    scan_points: (N_j,3) float32 world points of each window scan; scan_rect_T_world: the camera pose (world ->
    rectified camera) at each scan's own time (viewport culling); ref_rect_T_world: at the reference scan's time."""
    h, w = cam.height, cam.width
    kept, tags = [], []
    for tag, (pts, T) in enumerate(zip(scan_points, scan_rect_T_world, strict=True)):
        pix, _ = zbuffer.project(pts, T, cam.K, w, h, NEAR_Z_M, FAR_Z_M, True)
        inside = pts[pix >= 0]
        kept.append(inside)
        tags.append(np.full(inside.shape[0], tag, np.int64))
    pts = np.concatenate(kept) if kept else np.zeros((0, 3), np.float32)
    pts = pts[voxel_consistent(pts.astype(np.float64), np.concatenate(tags), voxel_m, min_scans)]
    pix, z = zbuffer.project(np.ascontiguousarray(pts), ref_rect_T_world, cam.K, w, h, NEAR_Z_M, FAR_Z_M, True)
    zmin = zbuffer.nearest_depth(pix, z, w, h)
    depth = np.where(np.isfinite(zmin), np.trunc(zmin * 100.0) / 100.0, np.nan).astype(np.float32)
    if extra_mask is not None:
        depth[extra_mask] = np.nan
    return depth
