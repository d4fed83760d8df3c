"""The square images and the forward range-image crop against hand-computed geometry."""

from __future__ import annotations

import numpy as np

from pipeline.camera_geometry import RectifiedCamera, distort_normalized
from schemas.rig import CameraModel
from stages.windows.images import ForwardCrop, SquareSampler, destagger


def _camera(distortion: tuple[float, float, float, float, float], yaw_rad: float) -> RectifiedCamera:
    model = CameraModel(480, 360, 340.0, 342.0, 241.0, 178.5, distortion)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rect_R_cam = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    K = np.array([[345.0, 0.0, 239.5], [0.0, 345.0, 179.5], [0.0, 0.0, 1.0]])
    return RectifiedCamera("cam", model, K, rect_R_cam, np.eye(4), "stereo")


def test_square_of_a_rectified_image_is_its_centred_crop_area_averaged() -> None:
    h, w, out = 240, 320, 192
    ramp = np.tile(np.arange(w, dtype=np.float32), (h, 1))  # value = column
    K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])
    sampler = SquareSampler.for_grid(h, w, out, K)
    got = sampler(ramp)
    side, x0 = 240, 40.0
    want_cols = x0 + (np.arange(out) + 0.5) * side / out - 0.5  # the centre of each output pixel's footprint
    np.testing.assert_allclose(got, np.tile(want_cols, (out, 1)), atol=1e-4)
    # K_out maps output pixel j to the rectified pixel at the centre of its footprint
    u_rect = (np.arange(out) - sampler.K_out[0, 2]) / sampler.K_out[0, 0] * K[0, 0] + K[0, 2]
    np.testing.assert_allclose(u_rect, want_cols, atol=1e-9)
    assert np.allclose(sampler(np.full((h, w, 3), 7.0, np.float32)), 7.0)


def test_square_rgb_samples_the_raw_pixel_of_each_rectified_ray() -> None:
    cam = _camera((-0.05, 0.01, 0.0005, -0.0003, 0.0), yaw_rad=0.02)
    out = 96
    sampler = SquareSampler.for_grid(cam.height, cam.width, out, cam.K, to_source=cam)
    assert sampler.ss == 4
    raw_cols = np.tile(np.arange(cam.model.width, dtype=np.float32), (cam.model.height, 1))
    raw_rows = np.tile(np.arange(cam.model.height, dtype=np.float32)[:, None], (1, cam.model.width))
    got_cols, got_rows = sampler(raw_cols), sampler(raw_rows)
    # independently: the ray of each output pixel through K_out, into the camera (R^T), distorted, projected
    v, u = np.mgrid[0:out, 0:out].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(sampler.K_out).T @ cam.rect_R_cam
    xd, yd = distort_normalized(rays[..., 0] / rays[..., 2], rays[..., 1] / rays[..., 2], cam.model.distortion)
    m = cam.model
    inner = (slice(2, -2), slice(2, -2))  # the border pixels may leave the raw image
    np.testing.assert_allclose(got_cols[inner], (m.fx * xd + m.cx)[inner], atol=0.05)
    np.testing.assert_allclose(got_rows[inner], (m.fy * yd + m.cy)[inner], atol=0.05)


def test_destagger_rolls_each_row_by_its_shift() -> None:
    image = np.arange(4 * 6).reshape(4, 6)
    shift = np.array([0, 1, 2, 5])
    got = destagger(image, shift)
    for h in range(4):
        for c in range(6):
            assert got[h, (c + shift[h]) % 6] == image[h, c]


def _ring(w: int, az0_rad: float, decreasing: bool) -> tuple[np.ndarray, np.ndarray]:
    """(16, w, 3) points at 10 m whose column azimuths run around the circle from az0."""
    step = -2 * np.pi / w if decreasing else 2 * np.pi / w
    az = az0_rad + step * np.arange(w)
    xyz = np.stack([10 * np.cos(az), 10 * np.sin(az), np.zeros(w)], -1)
    return np.tile(xyz, (16, 1, 1)), np.ones((16, w), bool)


def test_forward_crop_is_centred_on_body_forward_and_runs_left_to_right() -> None:
    for decreasing in (True, False):
        xyz, valid = _ring(1024, az0_rad=2.0, decreasing=decreasing)
        crop = ForwardCrop.measure([xyz], [valid], 90.0)
        assert crop.columns.size == 256
        az = np.degrees(np.arctan2(xyz[0, crop.columns, 1], xyz[0, crop.columns, 0]))
        assert np.all(np.diff(az) < 0), "left (+y) first"
        assert abs(az[128]) <= 360 / 1024 + 1e-9
        assert 44.0 < az[0] <= 45.5 and -45.5 <= az[-1] < -44.0
