"""Event-camera geometry: plumb_bob inverse, the pixel table, and stereo rectification (OpenCV's, as the reference)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from pipeline.camera_geometry import (
    distort_normalized,
    intrinsics,
    rectified_cameras,
    stereo_rectify,
    undistort_normalized,
)
from pipeline.errors import ConfigError
from schemas.rig import CameraModel, ClockFilterParams, PpsProtocol, Rig, SensorSpec, SyncSpec
from stages.events.rectify import build_pixel_maps, pixel_map

LENS = (-0.28, 0.07, 0.0008, -0.0005, 0.0)  # a wide VGA event-camera lens (stronger than the mini rig's)
CAM = CameraModel(640, 480, 320.0, 321.0, 319.5, 239.5, LENS)


def test_undistort_inverts_the_forward_model_to_1e_9_px() -> None:
    ys, xs = np.mgrid[0:480, 0:640].astype(np.float64)
    xd, yd = (xs - CAM.cx) / CAM.fx, (ys - CAM.cy) / CAM.fy
    x, y, ok = undistort_normalized(xd, yd, LENS)
    assert ok.all()
    rx, ry = distort_normalized(x, y, LENS)
    assert np.max(np.hypot(rx - xd, ry - yd)) * CAM.fx < 1e-9
    # barrel distortion: undistorted points lie farther out than distorted ones
    assert np.hypot(x[0, 0], y[0, 0]) > np.hypot(xd[0, 0], yd[0, 0])


def test_without_distortion_the_table_is_the_identity() -> None:
    cam = dataclasses.replace(CAM, distortion=(0.0, 0.0, 0.0, 0.0, 0.0))
    m = pixel_map(cam, np.eye(3), intrinsics(cam), "undistort")
    np.testing.assert_array_equal(m.lut, np.arange(640 * 480))
    assert m.unmapped_pixels == 0


def test_table_rounds_to_the_nearest_rectified_pixel_and_drops_the_rim() -> None:
    m = pixel_map(CAM, np.eye(3), intrinsics(CAM), "undistort")
    assert m.lut.dtype == np.int32 and m.lut.shape == (640 * 480,)
    # the corner maps outside under barrel distortion; the centre stays
    assert m.lut[0] == -1 and m.lut[240 * 640 + 320] == 240 * 640 + 320
    # a raw pixel: forward-project its table entry's pixel centre and land within 0.5 px (+ rounding) of it
    raw_x, raw_y = 100, 80
    v, u = divmod(int(m.lut[raw_y * 640 + raw_x]), 640)
    xd, yd = distort_normalized(np.array((u - CAM.cx) / CAM.fx), np.array((v - CAM.cy) / CAM.fy), LENS)
    assert abs(xd * CAM.fx + CAM.cx - raw_x) < 0.75 and abs(yd * CAM.fy + CAM.cy - raw_y) < 0.75
    assert 0.2 * 640 * 480 < m.unmapped_pixels < 0.45 * 640 * 480  # same focal length: this lens loses its rim


def _rot(axis: int, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def test_stereo_rectification_puts_points_on_the_same_row() -> None:
    right_T_left = np.eye(4)
    right_T_left[:3, :3] = _rot(1, 2.0) @ _rot(0, -1.0) @ _rot(2, 0.5)
    right_T_left[:3, 3] = [-0.12, 0.004, -0.002]  # right camera 12 cm to the right
    R_l, R_r, K = stereo_rectify(CAM, CAM, right_T_left)
    for R in (R_l, R_r):
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    rng = np.random.default_rng(0)
    pts_l = np.column_stack([rng.uniform(-5, 5, 50), rng.uniform(-2, 2, 50), rng.uniform(3, 40, 50)])
    pts_r = pts_l @ right_T_left[:3, :3].T + right_T_left[:3, 3]
    a, b = pts_l @ R_l.T, pts_r @ R_r.T
    np.testing.assert_allclose(a[:, 1] / a[:, 2], b[:, 1] / b[:, 2], atol=1e-12)  # same row
    np.testing.assert_allclose(a[:, 2], b[:, 2], atol=1e-12)  # parallel optical axes
    assert np.all(a[:, 0] / a[:, 2] > b[:, 0] / b[:, 2])  # positive disparity
    np.testing.assert_allclose(R_l[:, 2] @ np.array([0, 0, 1.0]), 1.0, atol=2e-3)  # rotations stay small
    assert K[0, 0] == K[1, 1] and K[0, 1] == 0 and np.array_equal(K[2], [0, 0, 1])


def test_a_misaligned_rig_pair_is_rectified_as_cv2_stereo_rectify_does() -> None:
    """0.5 deg yaw, 0.3 deg pitch, 2 cm / 1 cm off the baseline, unequal lenses: the rig's rectified cameras are
    OpenCV's R1, R2 and P1 (CALIB_ZERO_DISPARITY, alpha 0) exactly, as the reference's released K_rect and R3."""
    right_cam = dataclasses.replace(CAM, fx=318.0, fy=319.5, cx=321.2, cy=238.1,
                                    distortion=(-0.25, 0.06, -0.0004, 0.0007, 0.0))
    body_T_left = np.array([[0, 0, 1, 1.2], [-1, 0, 0, 0.06], [0, -1, 0, 1.5], [0, 0, 0, 1.0]])
    left_T_right = np.eye(4)
    left_T_right[:3, :3] = _rot(1, 0.5) @ _rot(0, 0.3)  # yaw about the optical y axis, pitch about x
    left_T_right[:3, 3] = [0.12, 0.02, 0.01]
    body_T_right = body_T_left @ left_T_right
    rig = _rig({"event_camera_0": _sensor("left", 0.06, CAM, body_T_left),
                "event_camera_1": _sensor("right", -0.06, right_cam, body_T_right)})
    cams = rectified_cameras(rig, "rig.yaml", "event_camera", ["event_camera_0", "event_camera_1"], "auto", "test")
    right_T_left = np.linalg.inv(left_T_right)
    R1, R2, P1, P2, *_ = cv2.stereoRectify(
        intrinsics(CAM), np.array([CAM.distortion]), intrinsics(right_cam), np.array([right_cam.distortion]),
        (640, 480), right_T_left[:3, :3].copy(), right_T_left[:3, 3].reshape(3, 1).copy(),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    np.testing.assert_allclose(cams["event_camera_0"].rect_R_cam, R1, atol=1e-12)
    np.testing.assert_allclose(cams["event_camera_1"].rect_R_cam, R2, atol=1e-12)
    for cam in cams.values():
        assert cam.mode == "stereo"
        np.testing.assert_allclose(cam.K, P1[:, :3], atol=1e-9)
    np.testing.assert_allclose(P2[:, :3], P1[:, :3], atol=1e-9)


def _sensor(role: str, x_m: float, camera: CameraModel | None, body_T: np.ndarray | None = None) -> SensorSpec:
    if body_T is None:
        body_T = np.array([[0, 0, 1, 1.2], [-1, 0, 0, x_m], [0, -1, 0, 1.5], [0, 0, 0, 1.0]])
    return SensorSpec("event_camera", f"/{role}", "event_camera_msgs/msg/EventPacket", role,
                      tuple(body_T.ravel().tolist()), SyncSpec("event_trigger", "EVENT"), camera=camera)


def _rig(sensors: dict[str, SensorSpec]) -> Rig:
    return Rig("test", sensors, PpsProtocol(), ClockFilterParams(0.025, (1e-6, 1e-9)))


def test_rig_with_two_event_cameras_is_stereo_rectified() -> None:
    rig = _rig({"event_camera_0": _sensor("right", -0.06, CAM), "event_camera_1": _sensor("left", 0.06, CAM)})
    maps = build_pixel_maps(rig, "rig.yaml", ["event_camera_0", "event_camera_1"], "auto")
    assert {m.mode for m in maps.values()} == {"stereo"}
    np.testing.assert_array_equal(maps["event_camera_0"].K, maps["event_camera_1"].K)
    single = build_pixel_maps(rig, "rig.yaml", ["event_camera_1"], "undistort")["event_camera_1"]
    assert single.mode == "undistort" and np.array_equal(single.R, np.eye(3))


def test_missing_calibration_and_impossible_stereo_are_config_errors() -> None:
    rig = _rig({"event_camera_0": _sensor("left", 0.0, None)})
    with pytest.raises(ConfigError, match=r"rig\.yaml: sensors\.event_camera_0 has no camera calibration"):
        build_pixel_maps(rig, "rig.yaml", ["event_camera_0"], "auto")
    rig = _rig({"event_camera_0": _sensor("left", 0.0, CAM)})
    with pytest.raises(ConfigError, match="rectify: stereo needs two event_camera sensors"):
        build_pixel_maps(rig, "rig.yaml", ["event_camera_0"], "stereo")
