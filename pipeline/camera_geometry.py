"""Camera geometry shared by every stage that works in image space: plumb_bob, OpenCV's stereo rectification, the
rectified camera of each rig camera.

The lens model is ROS `plumb_bob` (OpenCV's 5-coefficient model [k1, k2, p1, p2, k3]) on normalised coordinates;
pixel centres sit at integer coordinates (OpenCV's convention, as the rig's `cx = (W - 1) / 2` says). Its inverse
has no closed form; `undistort_normalized` solves it by Newton's method with the analytic Jacobian, to |residual|
< 1e-12 (about 1e-10 px). Written here rather than taken from OpenCV: it is 40 lines of numpy that run once per
camera, and `cv2.undistortPoints` does a fixed number of fixed-point iterations (5 by default, visibly short of
convergence in the corners of wide lenses).

Rectification (`stereo_rectify`) is OpenCV's own `cv2.stereoRectify(..., flags=CALIB_ZERO_DISPARITY, alpha=0)`
(Bouguet's method), what the reference pipeline rectifies with (REFERENCE_PIPELINE section 7, "Ground truth"), so
the rectified cameras (`K` = OpenCV's P1 intrinsics: its new focal length and principal point for alpha = 0; the
rotations R1 / R2) are the released dataset's. It was once written here: on the simulator's parallel
pairs the two agree, but on a real, slightly misaligned pair OpenCV takes the smallest rotation bringing the
baseline onto x and its own new camera, and a hand-written copy differed by 0.0127 deg and ~11 % of the pixel table.
With one camera of a kind (or mode `undistort`) the rectified camera is the original pinhole without distortion
(R = I). `rectified_cameras` makes that choice for the cameras of one kind (`event_camera`, `flir_camera`) of a rig.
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
class RectifiedCamera:
    """The distortion-free camera a rig camera's images are rectified into.

    model: the sensor's calibration (raw, distorted); K: (3, 3) float64 rectified intrinsics (px);
    rect_R_cam: (3, 3) float64 rotation from the camera's optical frame to the rectified frame;
    body_T_cam: (4, 4) float64 the camera's optical frame in the body frame (rig.yaml);
    mode: "stereo", "undistort" or "none" (no undistortion: K is the raw pinhole, distortion ignored).
    The rectified frame in the body frame is ``body_T_rect = body_T_cam @ [[rect_R_cam.T, 0], [0, 1]]``.
    """

    name: str
    model: CameraModel
    K: np.ndarray
    rect_R_cam: np.ndarray
    body_T_cam: np.ndarray
    mode: str

    @property
    def width(self) -> int:
        """Rectified image width (px), equal to the sensor's."""
        return self.model.width

    @property
    def height(self) -> int:
        """Rectified image height (px), equal to the sensor's."""
        return self.model.height

    @property
    def body_T_rect(self) -> np.ndarray:
        """(4, 4) float64 pose of the rectified camera frame (x right, y down, z forward) in the body frame."""
        cam_T_rect = np.eye(4)
        cam_T_rect[:3, :3] = self.rect_R_cam.T
        return self.body_T_cam @ cam_T_rect

    def info(self) -> dict[str, object]:
        """JSON-able summary for manifests and reports."""
        return {"mode": self.mode, "size_px": [self.width, self.height], "K": self.K.tolist(),
                "rect_R_cam": self.rect_R_cam.tolist()}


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


def stereo_rectify(left: CameraModel, right: CameraModel, right_T_left: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OpenCV's rectification of a stereo pair of equal size: (R_left, R_right, K), each (3, 3) float64; R_* are
    rect_R_cam, K the shared rectified intrinsics (P1 = P2 but for the baseline column).

    right_T_left: (4, 4) maps left-camera points to right-camera points (x_r = R x_l + T, OpenCV's R and T). After
    rotation both optical axes are parallel and the baseline lies along the rectified x axis.
    """
    import cv2  # only stereo rigs need it

    R, T = right_T_left[:3, :3], right_T_left[:3, 3]
    if float(np.linalg.norm(T)) < 1e-9:
        raise ConfigError("stereo cameras have no baseline (same position in rig.yaml body_T_sensor)")
    if np.trace(R) < 1.0:  # relative rotation above 90 deg
        raise ConfigError("stereo cameras face directions more than 90 deg apart; check body_T_sensor in rig.yaml")
    if abs(T[2]) > np.hypot(T[0], T[1]):
        raise ConfigError("stereo baseline is mostly along the optical axis; the cameras cannot be rectified")
    R1, R2, P1, *_ = cv2.stereoRectify(
        intrinsics(left), np.asarray(left.distortion, np.float64)[None], intrinsics(right),
        np.asarray(right.distortion, np.float64)[None], (left.width, left.height), np.ascontiguousarray(R),
        np.ascontiguousarray(T).reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    return np.asarray(R1, np.float64), np.asarray(R2, np.float64), np.asarray(P1[:, :3], np.float64)


def camera_model(rig_file: str, name: str, sensor: SensorSpec, needed_for: str) -> CameraModel:
    """The calibration of camera `name`, or a ConfigError naming rig.yaml and what needs it."""
    if sensor.camera is None:
        raise ConfigError(
            f"{rig_file}: sensors.{name} has no camera calibration (camera: width, height, fx, fy, cx, cy, "
            f"distortion); {needed_for}. Add the block to the rig bundle"
        )
    return sensor.camera


def _body_T(sensor: SensorSpec) -> np.ndarray:
    return np.asarray(sensor.body_T_sensor, dtype=np.float64).reshape(4, 4)


def rectified_cameras(rig: Rig, rig_file: str, kind: str, cameras: list[str], mode: RectifyMode,
                      needed_for: str) -> dict[str, RectifiedCamera]:
    """The rectified camera of each of `cameras` (rig sensor names of kind `kind`).

    mode `auto`: `stereo` when the rig has exactly two cameras of `kind` with roles left and right, else
    `undistort`. A missing calibration, or `stereo` without a left/right pair of equal size, is a ConfigError
    naming rig.yaml (`needed_for` says which stage needs it).
    """
    of_kind = {n: s for n, s in rig.sensors.items() if s.kind == kind}
    by_role = {s.role: n for n, s in of_kind.items()}
    pair = len(of_kind) == 2 and {"left", "right"} <= set(by_role)
    if mode == "auto":
        mode = "stereo" if pair else "undistort"
    models = {n: camera_model(rig_file, n, rig.sensors[n], needed_for) for n in cameras}
    if mode != "stereo":
        return {n: RectifiedCamera(n, m, intrinsics(m), np.eye(3), _body_T(rig.sensors[n]), mode)
                for n, m in models.items()}
    if not pair:
        raise ConfigError(
            f"{rig_file}: rectify: stereo needs two {kind} sensors with roles left and right, found "
            f"{ {n: s.role for n, s in of_kind.items()} }; set rectify to undistort"
        )
    left, right = by_role["left"], by_role["right"]
    cl = camera_model(rig_file, left, of_kind[left], needed_for)
    cr = camera_model(rig_file, right, of_kind[right], needed_for)
    if (cl.width, cl.height) != (cr.width, cr.height):
        raise ConfigError(f"{rig_file}: stereo cameras {left} and {right} differ in size "
                          f"({cl.width}x{cl.height} vs {cr.width}x{cr.height}); set rectify to undistort")
    R_left, R_right, K = stereo_rectify(cl, cr, np.linalg.inv(_body_T(of_kind[right])) @ _body_T(of_kind[left]))
    rot = {left: R_left, right: R_right}
    return {n: RectifiedCamera(n, models[n], K, rot[n], _body_T(rig.sensors[n]), "stereo") for n in cameras}
