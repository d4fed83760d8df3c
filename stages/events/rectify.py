"""Event-camera pixel lookup table: each raw sensor pixel's rectified pixel, computed once per camera.

An event's pixel is moved once through a precomputed table (`PixelMap.lut`), never per event through the lens
model: for each raw sensor pixel (x, y) (pixel centres at integer coordinates) the table holds the linear index
``v * W + u`` of the rectified pixel it lands on (nearest pixel centre), or -1 when it lands outside the image
(those events are counted, then dropped). The lens model, its inverse and the choice of rectified camera (stereo
for a left/right pair, else undistort) are `pipeline.camera_geometry`'s, shared with the ground-truth stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.camera_geometry import RectifyMode, rectified_cameras, undistort_normalized
from schemas.rig import CameraModel, Rig


@dataclass(frozen=True)
class PixelMap:
    """Raw sensor pixel -> rectified pixel, for one camera.

    lut: (H_raw * W_raw,) int32, indexed by ``y * W_raw + x``: rectified linear index ``v * width + u``, or -1.
    width, height: the rectified image size (px); equal to the sensor's.
    K: (3, 3) float64 intrinsics of the rectified (distortion-free) camera.
    R: (3, 3) float64 rotation from the camera's optical frame to the rectified frame (rect_R_cam).
    mode: "stereo", "undistort" or "none".
    unmapped_pixels: raw pixels whose lut entry is -1 (outside the image, or no converged inverse).
    """

    lut: np.ndarray
    width: int
    height: int
    K: np.ndarray
    R: np.ndarray
    mode: str
    unmapped_pixels: int

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the rectified image."""
        return self.height, self.width

    def info(self) -> dict[str, object]:
        """JSON-able summary for the manifest."""
        return {"mode": self.mode, "size_px": [self.width, self.height], "K": self.K.tolist(),
                "rect_R_cam": self.R.tolist(), "unmapped_pixels": self.unmapped_pixels}


def pixel_map(cam: CameraModel, R: np.ndarray, K_new: np.ndarray, mode: str, iterations: int = 20) -> PixelMap:
    """The lookup table of camera `cam`: raw pixel -> undistort -> rotate by R -> project with K_new -> round."""
    w, h = cam.width, cam.height
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    if mode == "none":
        ok = np.ones((h, w), dtype=bool)
        u, v = xs, ys
    else:
        xd = (xs - cam.cx) / cam.fx
        yd = (ys - cam.cy) / cam.fy
        x, y, ok = undistort_normalized(xd, yd, cam.distortion, iterations)
        rays = np.stack([x, y, np.ones_like(x)], axis=-1) @ R.T
        z = rays[..., 2]
        ok &= z > 1e-9
        zs = np.where(ok, z, 1.0)
        u = K_new[0, 0] * rays[..., 0] / zs + K_new[0, 2]
        v = K_new[1, 1] * rays[..., 1] / zs + K_new[1, 2]
    iu = np.floor(u + 0.5)
    iv = np.floor(v + 0.5)
    ok &= (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
    lut = np.where(ok, iv * w + iu, -1).astype(np.int32).ravel()
    return PixelMap(lut, w, h, np.asarray(K_new, dtype=np.float64), np.asarray(R, dtype=np.float64), mode,
                    int((lut < 0).sum()))


def build_pixel_maps(rig: Rig, rig_file: str, cameras: list[str], mode: RectifyMode,
                     iterations: int = 20) -> dict[str, PixelMap]:
    """One PixelMap per camera in `cameras` (rig sensor names of kind event_camera); see `rectified_cameras`."""
    rect = rectified_cameras(rig, rig_file, "event_camera", cameras, mode, "the events stage needs it to rectify "
                             "the events")
    return {n: pixel_map(r.model, r.rect_R_cam, r.K, r.mode, iterations) for n, r in rect.items()}
