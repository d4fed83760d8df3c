"""Default sensor placement on the ego car (body frame x forward, y left, z up; origin on the ground under the
rear axle) and pinhole/plumb_bob camera models for the simulator.

Camera optical frames are x right, y down, z forward. `BODY_T_LIDAR` is the pose of the Ouster *sensor* frame
(the frame ouster-sdk's XYZLut returns points in, use_extrinsics=False), mounted level and facing forward.
"""

from __future__ import annotations

import numpy as np

# Optical frame axes expressed in the body frame: x_cam = -y_body, y_cam = -z_body, z_cam = +x_body.
_BODY_R_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

CAMERA_HEIGHT_M = 1.55
CAMERA_X_M = 1.20
CAMERA_PITCH_DOWN_DEG = 3.0
RGB_BASELINE_M = 0.40
EVENT_BASELINE_M = 0.64


def _rot_y(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_pose(rotation: np.ndarray, translation_m: np.ndarray) -> np.ndarray:
    """4x4 float64 homogeneous transform from a 3x3 rotation and a translation (3,)."""
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation_m
    return out


def body_T_forward_camera(y_m: float, x_m: float = CAMERA_X_M, z_m: float = CAMERA_HEIGHT_M,
                          pitch_down_deg: float = CAMERA_PITCH_DOWN_DEG, yaw_deg: float = 0.0) -> np.ndarray:
    """body_T_camera of a forward-looking camera (optical frame) at (x_m, y_m, z_m), pitched down, yawed."""
    rot = _rot_z(np.deg2rad(yaw_deg)) @ _rot_y(np.deg2rad(pitch_down_deg)) @ _BODY_R_OPTICAL
    return make_pose(rot, np.array([x_m, y_m, z_m]))


# Stereo pairs are parallel (same rotation), baseline along body y; left camera at +y.
BODY_T_RGB_LEFT = body_T_forward_camera(+RGB_BASELINE_M / 2)
BODY_T_RGB_RIGHT = body_T_forward_camera(-RGB_BASELINE_M / 2)
BODY_T_EVENT_LEFT = body_T_forward_camera(+EVENT_BASELINE_M / 2)
BODY_T_EVENT_RIGHT = body_T_forward_camera(-EVENT_BASELINE_M / 2)
BODY_T_THERMAL = body_T_forward_camera(0.0, z_m=CAMERA_HEIGHT_M + 0.08)
# Ouster on the roof, level, 0.5 deg mounting yaw so that a missing extrinsic shows up in tests.
BODY_T_LIDAR = make_pose(_rot_z(np.deg2rad(0.5)), np.array([0.95, 0.0, 1.85]))
# VectorNav at the body origin, axes aligned with the body (the IMU model, imu.py, relies on this).
BODY_T_IMU = np.eye(4)
# GNSS antenna phase centre on the roof (position only).
BODY_P_GNSS_ANTENNA_M = np.array([0.60, -0.30, 1.60])

# plumb_bob (k1, k2, p1, p2, k3): modest barrel distortion.
DEFAULT_PLUMB_BOB = np.array([-0.05, 0.01, 0.0005, -0.0003, 0.0])


def pinhole_K(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """3x3 float64 intrinsics with square pixels, principal point at the image centre.

    Pixel centres sit at integer coordinates (OpenCV/ROS), so the centre is ((width-1)/2, (height-1)/2)."""
    if not (0.0 < hfov_deg < 179.0):
        raise ValueError(f"pinhole_K hfov_deg={hfov_deg} is out of range; use 0 < hfov_deg < 179")
    if width <= 0 or height <= 0:
        raise ValueError(f"pinhole_K width={width} height={height}; both must be positive")
    f = (width / 2.0) / np.tan(np.deg2rad(hfov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
