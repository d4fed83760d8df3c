"""The projection kernels, encodings and ego-motion flow of the ground-truth stage, on synthetic scenes."""

from __future__ import annotations

import numpy as np
import pytest

from stages.ground_truth import zbuffer
from stages.ground_truth.encoding import FLOW_INVALID, decode_depth_m, decode_flow, encode_depth_cm, encode_flow
from stages.ground_truth.flow import ego_flow

K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
W, H = 64, 48


def _pixels_at(u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(N,3) camera-frame points that project to (u, v) at depth z (identity pose: world = camera)."""
    return np.column_stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z]).astype(np.float32)


def test_project_rounds_to_the_nearest_pixel_and_the_reference_truncates() -> None:
    pts = _pixels_at(np.array([10.6, 10.4, -0.4]), np.array([5.3, 5.3, 5.3]), np.array([4.0, 4.0, 4.0]))
    pix, z = zbuffer.project(pts, np.eye(4), K, W, H, 0.5, 100.0)
    assert pix.tolist() == [5 * W + 11, 5 * W + 10, 5 * W + 0]
    np.testing.assert_allclose(z, 4.0, rtol=1e-6)
    pix_t, _ = zbuffer.project(pts, np.eye(4), K, W, H, 0.5, 100.0, True)
    assert pix_t.tolist() == [5 * W + 10, 5 * W + 10, 5 * W + 0]  # truncation toward zero keeps -0.4 in column 0
    far = zbuffer.project(_pixels_at(np.array([3.0]), np.array([3.0]), np.array([150.0])), np.eye(4), K, W, H,
                          0.5, 100.0)[0]
    assert far.tolist() == [-1]


def _striped_wall_behind_fence() -> tuple[np.ndarray, np.ndarray]:
    """A wall at 20 m filling the image, a fence at 5 m on the left half with a 1-px gap every 3 rows."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    wall = _pixels_at(u.ravel(), v.ravel(), np.full(u.size, 20.0))
    fence_px = (u < W // 2) & (v % 3 != 0)
    fence = _pixels_at(u[fence_px], v[fence_px], np.full(int(fence_px.sum()), 5.0))
    return wall, fence


def test_see_through_rejects_the_wall_seen_between_fence_slats_but_keeps_its_edge_and_the_open_part() -> None:
    wall, fence = _striped_wall_behind_fence()
    pix, z = zbuffer.project(np.concatenate([wall, fence]), np.eye(4), K, W, H, 0.5, 100.0)
    zmin = zbuffer.nearest_depth(pix, z, W, H)
    hidden = zbuffer.see_through(zmin, 3, 20.0, 0.08)
    gaps = np.zeros((H, W), bool)
    gaps[::3, : W // 2] = True
    assert hidden[gaps][W // 2:].all()  # interior gaps (past the first row) show the wall: rejected
    assert not hidden[:, W // 2 + 1:].any()  # the wall right of the fence edge is visible: kept
    assert not hidden[zmin < 10].any()  # the fence itself is never hidden


def test_see_through_keeps_a_ground_plane() -> None:
    v, u = np.mgrid[H // 2 + 1:H, 0:W].astype(np.float64)
    z = 1.5 * K[1, 1] / (v - K[1, 2])  # a camera 1.5 m above flat ground
    pix, zz = zbuffer.project(_pixels_at(u.ravel(), v.ravel(), z.ravel()), np.eye(4), K, W, H, 0.5, 100.0)
    zmin = zbuffer.nearest_depth(pix, zz, W, H)
    assert not zbuffer.see_through(zmin, 4, 40.0, 0.08).any()


def test_surface_depth_averages_the_front_surface_only() -> None:
    pix = np.array([0, 0, 0, 0, 1], np.int64)
    z = np.array([10.0, 10.15, 9.9, 14.0, 3.0], np.float32)
    zmin = zbuffer.nearest_depth(pix, z, 2, 1)
    depth, count = zbuffer.surface_depth(pix, z, zmin, np.ones((1, 2), bool), 0.03)
    assert count.tolist() == [[3, 1]]
    np.testing.assert_allclose(depth[0], [np.mean([10.0, 10.15, 9.9]), 3.0], rtol=1e-6)


def test_edge_ring_and_hole_filling() -> None:
    d = np.full((5, 5), 10.0, np.float32)
    d[:, 3:] = 30.0
    ring = zbuffer.near_side_of_edges(d, 0.1)
    assert ring[:, 2].all() and ring.sum() == 5  # the near column touching the far surface
    h = np.full((5, 5), 10.0, np.float32)
    h[2, 2] = np.inf
    h[0, 0] = np.inf
    filled = zbuffer.fill_holes(h, 0.03)
    assert filled[2, 2] == pytest.approx(10.0) and np.isinf(filled[0, 0])  # border pixels are not filled
    h[1, 1] = 30.0
    assert np.isinf(zbuffer.fill_holes(h, 0.03)[2, 2])  # neighbours on two surfaces: left empty


def test_depth_is_rounded_to_cm_and_flow_to_an_eighth_pixel() -> None:
    depth = np.array([[1.004, 1.006, np.nan, 0.0, 1000.0]], np.float32)
    cm = encode_depth_cm(depth)
    assert cm.tolist() == [[100, 101, 0, 0, 65535]]
    np.testing.assert_allclose(decode_depth_m(cm)[0, :2], [1.0, 1.01])
    flow = np.array([[[0.06, -1.94], [np.nan, 1.0], [5000.0, 0.0]]], np.float32)
    enc = encode_flow(flow)
    assert enc[0, 0].tolist() == [0, -16] and (enc[0, 1:] == FLOW_INVALID).all()
    dec = decode_flow(enc)
    assert dec[0, 0].tolist() == [0.0, -2.0] and np.isnan(dec[0, 1:]).all()


def test_ego_flow_of_a_pure_rotation_and_a_forward_translation() -> None:
    depth = np.full((H, W), 10.0)
    yaw = np.deg2rad(1.0)  # the camera turns right about its y axis: the scene moves left in the image
    R = np.array([[np.cos(yaw), 0, -np.sin(yaw)], [0, 1, 0], [np.sin(yaw), 0, np.cos(yaw)]])
    T = np.eye(4)
    T[:3, :3] = R
    flow = ego_flow(depth, K, T)
    cu, cv = int(K[0, 2]), int(K[1, 2])
    x = (cu - K[0, 2]) / K[0, 0]  # the pixel's ray, rotated by -yaw about y
    assert flow[cv, cu, 0] == pytest.approx(K[0, 0] * np.tan(np.arctan(x) - yaw) + K[0, 2] - cu, abs=1e-4)
    T = np.eye(4)
    T[2, 3] = -1.0  # the camera moves 1 m forward: points come 1 m closer, flow expands from the centre
    flow = ego_flow(depth, K, T)
    u, v = 60, 10
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    assert flow[v, u, 0] == pytest.approx(K[0, 0] * x * 10 / 9 + K[0, 2] - u, abs=1e-4)
    assert flow[v, u, 1] == pytest.approx(K[1, 1] * y * 10 / 9 + K[1, 2] - v, abs=1e-4)
    T[2, 3] = -10.5  # past the points: behind the camera, no flow
    assert np.isnan(ego_flow(depth, K, T)).all()
