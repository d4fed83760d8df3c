"""Event-camera geometry: the plumb_bob inverse, stereo rectification, and the per-pixel lookup table.

An event's pixel is moved once through a precomputed table (`PixelMap.lut`), never per event through the lens
model: for each raw sensor pixel (x, y) (pixel centres at integer coordinates, OpenCV's convention, as the rig's
`cx = (W - 1) / 2` says) the table holds the linear index ``v * W + u`` of the rectified pixel it lands on
(nearest pixel centre), or -1 when it lands outside the image (those events are counted, then dropped).

The lens model is ROS `plumb_bob` (OpenCV's 5-coefficient model [k1, k2, p1, p2, k3]) on normalised coordinates.
Its inverse has no closed form; `undistort_normalized` solves it by Newton's method with the analytic Jacobian,
to |residual| < 1e-12 (about 1e-10 px), for the W*H pixels at once. Written here rather than taken from OpenCV:
it is 40 lines of numpy that run once per camera, `cv2.undistortPoints` does a fixed number of fixed-point
iterations (5 by default, visibly short of convergence in the corners of wide lenses) and OpenCV would be a 60 MB
dependency used for nothing else. A pixel whose solution does not converge (beyond the model's fold) is treated
as outside the image. Tests check the round trip through the forward model.

Rectification (`stereo_rectify`) is Bouguet's, as `cv2.stereoRectify` does it: each camera is rotated by half
the relative rotation, then both by the rotation that puts the baseline on the x axis; both share one pinhole
camera (focal length and principal point averaged over the two cameras) and the sensor's size. With one event
camera (or `rectify: undistort`) the rectified camera is the original pinhole without distortion (R = I).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from pipeline.errors import ConfigError
from schemas.rig import CameraModel, Rig, SensorSpec

RectifyMode = Literal["auto", "stereo", "undistort", "none"]
UNDISTORT_TOL = 1e-12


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


def distort_normalized(x: np.ndarray, y: np.ndarray, d: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """plumb_bob forward model: undistorted normalised (x, y) -> distorted normalised (xd, yd), any equal shapes."""
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd


def undistort_normalized(xd: np.ndarray, yd: np.ndarray, d: tuple[float, ...],
                         iterations: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """plumb_bob inverse by Newton's method: distorted normalised (xd, yd) -> (x, y, converged), float64 / bool.

    Starts from (xd, yd); converged means |distort(x, y) - (xd, yd)| < 1e-12 with a positive radial factor.
    """
    k1, k2, p1, p2, k3 = d
    xd = np.asarray(xd, dtype=np.float64)
    yd = np.asarray(yd, dtype=np.float64)
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        fx, fy = distort_normalized(x, y, d)
        ex, ey = fx - xd, fy - yd
        jxx = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
        jyy = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
        jxy = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
        det = jxx * jyy - jxy * jxy
        det = np.where(np.abs(det) < 1e-300, 1e-300, det)
        x = x - (jyy * ex - jxy * ey) / det
        y = y - (jxx * ey - jxy * ex) / det
    fx, fy = distort_normalized(x, y, d)
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    ok = np.isfinite(x) & np.isfinite(y) & (np.hypot(fx - xd, fy - yd) < UNDISTORT_TOL) & (radial > 0)
    return x, y, ok


def intrinsics(cam: CameraModel) -> np.ndarray:
    """(3, 3) float64 pinhole matrix of a camera model."""
    return np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])


def _rodrigues(rotvec: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(rotvec))
    if theta < 1e-15:
        return np.eye(3)
    k = rotvec / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * kx + (1.0 - np.cos(theta)) * (kx @ kx)


def _rotvec(R: np.ndarray) -> np.ndarray:
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos))
    if theta < 1e-15:
        return np.zeros(3)
    if np.pi - theta < 1e-6:
        raise ConfigError("stereo event cameras face opposite directions (relative rotation ~180 deg); "
                          "check body_T_sensor in rig.yaml")
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * (theta / (2.0 * np.sin(theta)))


def stereo_rectify(right_T_left: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bouguet rectifying rotations (R_left, R_right), each (3, 3) float64 rect_R_cam.

    right_T_left: (4, 4) maps left-camera points to right-camera points (x_r = R x_l + T). After rotation both
    cameras' optical axes are parallel and the baseline lies along the rectified x axis (R_right @ T ~ (tx, 0, 0)).
    """
    R = right_T_left[:3, :3]
    T = right_T_left[:3, 3]
    r_right = _rodrigues(-0.5 * _rotvec(R))
    r_left = r_right.T
    t = r_right @ T
    norm = float(np.linalg.norm(t))
    if norm < 1e-9:
        raise ConfigError("stereo event cameras have no baseline (same position in rig.yaml body_T_sensor)")
    e1 = t / norm * (1.0 if t[0] >= 0 else -1.0)
    e2 = np.array([-e1[1], e1[0], 0.0])
    n2 = float(np.linalg.norm(e2))
    if n2 < 1e-9:
        raise ConfigError("stereo baseline is along the optical axis; event cameras cannot be rectified")
    e2 /= n2
    rect = np.stack([e1, e2, np.cross(e1, e2)])
    return rect @ r_left, rect @ r_right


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


def _camera(rig_file: str, name: str, sensor: SensorSpec) -> CameraModel:
    if sensor.camera is None:
        raise ConfigError(
            f"{rig_file}: sensors.{name} has no camera calibration (camera: width, height, fx, fy, cx, cy, "
            "distortion); the events stage needs it to rectify the events. Add the block to the rig bundle"
        )
    return sensor.camera


def build_pixel_maps(rig: Rig, rig_file: str, cameras: list[str], mode: RectifyMode,
                     iterations: int = 20) -> dict[str, PixelMap]:
    """One PixelMap per camera in `cameras` (rig sensor names of kind event_camera).

    mode `auto`: `stereo` when the rig has exactly two event cameras with roles left and right, else `undistort`.
    A missing calibration, or `stereo` without a left/right pair of equal size, is a ConfigError naming rig.yaml.
    """
    event_cams = {n: s for n, s in rig.sensors.items() if s.kind == "event_camera"}
    by_role = {s.role: n for n, s in event_cams.items()}
    pair = len(event_cams) == 2 and {"left", "right"} <= set(by_role)
    if mode == "auto":
        mode = "stereo" if pair else "undistort"
    models = {n: _camera(rig_file, n, rig.sensors[n]) for n in cameras}
    if mode != "stereo":
        return {n: pixel_map(m, np.eye(3), intrinsics(m), mode, iterations) for n, m in models.items()}
    if not pair:
        raise ConfigError(
            f"{rig_file}: rectify: stereo needs two event cameras with roles left and right, found "
            f"{ {n: s.role for n, s in event_cams.items()} }; set events.rectify to undistort"
        )
    left, right = by_role["left"], by_role["right"]
    cl, cr = _camera(rig_file, left, event_cams[left]), _camera(rig_file, right, event_cams[right])
    if (cl.width, cl.height) != (cr.width, cr.height):
        raise ConfigError(f"{rig_file}: stereo event cameras {left} and {right} differ in size "
                          f"({cl.width}x{cl.height} vs {cr.width}x{cr.height}); set events.rectify to undistort")
    body_T_left = np.asarray(event_cams[left].body_T_sensor, dtype=np.float64).reshape(4, 4)
    body_T_right = np.asarray(event_cams[right].body_T_sensor, dtype=np.float64).reshape(4, 4)
    R_left, R_right = stereo_rectify(np.linalg.inv(body_T_right) @ body_T_left)
    f = float(np.mean([cl.fx, cl.fy, cr.fx, cr.fy]))
    K = np.array([[f, 0.0, (cl.cx + cr.cx) / 2], [0.0, f, (cl.cy + cr.cy) / 2], [0.0, 0.0, 1.0]])
    rot = {left: R_left, right: R_right}
    return {n: pixel_map(models[n], rot[n], K, "stereo", iterations) for n in cameras}
