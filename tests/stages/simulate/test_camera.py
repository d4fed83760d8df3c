"""Camera renderer: exact distortion inversion, known-plane depth, flow = reprojection (static and moving)."""

import numpy as np
import pytest

from stages.simulate.camera import (
    AMBIENT,
    DIFFUSE,
    camera_rays,
    distort_normalized,
    project_points,
    render_camera,
    render_rectified_truth,
    undistort_normalized,
)
from stages.simulate.mesh import CLASS_ID, MeshBuilder
from stages.simulate.rig_geometry import BODY_T_RGB_LEFT, DEFAULT_PLUMB_BOB, body_T_forward_camera, pinhole_K
from stages.simulate.textures import TEX_FLAT
from stages.simulate.trajectory import Trajectory
from stages.simulate.world import SUN_DIR_WORLD, World

NS = 1_000_000_000
W, H = 240, 180
K = pinhole_K(W, H, 70.0)


@pytest.fixture(scope="module")
def street() -> tuple[Trajectory, World]:
    traj = Trajectory(seed=8, duration_s=15.0, t0_ns=3 * NS)
    return traj, World.build(8, traj)


def _cam_pose(traj: Trajectory, t_ns: int) -> np.ndarray:
    return traj.world_T_body(np.array([t_ns]))[0] @ BODY_T_RGB_LEFT


def _backproject_world(depth: np.ndarray, world_T_cam: np.ndarray) -> np.ndarray:
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    z = depth.astype(np.float64)
    p_cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1).reshape(-1, 3)
    return p_cam @ world_T_cam[:3, :3].T + world_T_cam[:3, 3]


def _reproject(p_world: np.ndarray, world_T_cam_next: np.ndarray) -> np.ndarray:
    inv = np.linalg.inv(world_T_cam_next)
    p = p_world @ inv[:3, :3].T + inv[:3, 3]
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    return (project_points(K, None, p) - np.stack([u.ravel(), v.ravel()], axis=1)).reshape(H, W, 2)


def test_distortion_inversion_is_exact() -> None:
    rays = camera_rays(K, DEFAULT_PLUMB_BOB, W, H)
    pix = project_points(K, DEFAULT_PLUMB_BOB, rays)
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    err = np.abs(pix - np.stack([u.ravel(), v.ravel()], axis=1)).max()
    assert err < 1e-6
    xy_d = np.random.default_rng(0).uniform(-0.8, 0.8, (5000, 2))
    xy = undistort_normalized(xy_d, DEFAULT_PLUMB_BOB)
    assert np.abs(distort_normalized(xy, DEFAULT_PLUMB_BOB) - xy_d).max() * K[0, 0] < 1e-6
    # the distortion is real: corner rays differ from the pinhole ones by pixels
    pinhole = project_points(K, None, rays)
    assert np.abs(pinhole - pix).max() > 2.0
    assert camera_rays(K, DEFAULT_PLUMB_BOB, W, H) is rays, "ray tables are cached"
    with pytest.raises(ValueError, match="invertible"):
        undistort_normalized(np.array([[3.0, 3.0]]), np.array([-0.5, 0.0, 0.0, 0.0, 0.0]))


def test_known_plane_renders_expected_depth_and_shading() -> None:
    b = MeshBuilder()
    b.quad(
        np.array([12.0, -50, -50]),
        np.array([12.0, 50, -50]),
        np.array([12.0, 50, 50]),
        np.array([12.0, -50, 50]),
        0.5,
        TEX_FLAT,
        3,
        CLASS_ID["building"],
    )
    world = World(b.build())
    body_T_cam = body_T_forward_camera(0.0, x_m=2.0, z_m=1.5, pitch_down_deg=0.0)
    depth, flow, dyn = render_rectified_truth(world, K, W, H, body_T_cam, 0, body_T_cam, NS)
    np.testing.assert_allclose(depth, 10.0, atol=1e-5)
    np.testing.assert_allclose(flow, 0.0, atol=1e-4)
    assert not dyn.any()
    # tilt the camera 10 deg down: depth along the optical axis varies with the row exactly as a plane does
    tilted = body_T_forward_camera(0.0, x_m=2.0, z_m=1.5, pitch_down_deg=10.0)
    d2, _, _ = render_rectified_truth(world, K, W, H, tilted, 0, tilted, NS)
    v = np.arange(H, dtype=np.float64)[:, None]
    # world x travelled per unit of optical-axis depth, per image row
    ray_x = np.cos(np.deg2rad(10.0)) - np.sin(np.deg2rad(10.0)) * (v - K[1, 2]) / K[1, 1]
    np.testing.assert_allclose(d2, np.broadcast_to(10.0 / ray_x, (H, W)), rtol=1e-5)
    img = render_camera(world, K, DEFAULT_PLUMB_BOB, W, H, body_T_cam, 0)
    shade = 0.5 * (AMBIENT + DIFFUSE * max(0.0, float(-SUN_DIR_WORLD[0])))
    np.testing.assert_allclose(img.intensity, shade, atol=1e-5)
    assert (img.class_id == CLASS_ID["building"]).all()


def test_static_flow_equals_reprojection_of_depth(street: tuple[Trajectory, World]) -> None:
    traj, world = street
    t, t_next = traj.t0_ns + 7 * NS, traj.t0_ns + 7 * NS + 10_000_000
    pose, pose_next = _cam_pose(traj, t), _cam_pose(traj, t_next)
    depth, flow, dyn = render_rectified_truth(world, K, W, H, pose, t, pose_next, t_next)
    assert np.isinf(depth).any() and np.isfinite(depth).mean() > 0.5, "sky and structure both visible"
    expect = _reproject(_backproject_world(np.where(np.isfinite(depth), depth, 1.0), pose), pose_next)
    static = np.isfinite(depth) & ~dyn
    np.testing.assert_allclose(flow[static], expect[static], atol=2e-3)
    assert np.abs(flow[static]).max() > 1.0, "the ego moves ~0.1 m per frame: near pixels flow by pixels"
    sky = ~np.isfinite(depth)
    assert np.isfinite(flow[sky]).all()


def test_moving_vehicles_in_mask_and_flow_includes_their_motion(street: tuple[Trajectory, World]) -> None:
    traj, world = street
    rays = camera_rays(K, None, W, H)
    seen = {v.object_id: (0, 0) for v in world.vehicles}  # id -> (best pixel count, time)
    for t in traj.sample_times_ns(10.0):
        pose = _cam_pose(traj, int(t))
        ids = world.cast(pose[:3, 3], rays @ pose[:3, :3].T, int(t)).object_id
        for vid in seen:
            n = int((ids == vid).sum())
            if n > seen[vid][0]:
                seen[vid] = (n, int(t))
    assert all(n > 200 for n, _ in seen.values()), f"both the crossing and the oncoming car are seen: {seen}"
    for car in world.vehicles:
        t = seen[car.object_id][1]
        t_next = t + 10_000_000
        pose, pose_next = _cam_pose(traj, t), _cam_pose(traj, t_next)
        depth, flow, dyn = render_rectified_truth(world, K, W, H, pose, t, pose_next, t_next)
        on_car = (world.cast(pose[:3, 3], rays @ pose[:3, :3].T, t).object_id == car.object_id).reshape(H, W)
        np.testing.assert_array_equal(on_car, dyn)
        img = render_camera(world, K, DEFAULT_PLUMB_BOB, W, H, pose, t)
        assert img.dynamic_mask.sum() > 150
        assert (img.class_id[img.dynamic_mask] == CLASS_ID["moving_vehicle"]).all()
        p_world = _backproject_world(np.where(np.isfinite(depth), depth, 1.0), pose)
        move = car.world_T_vehicle(t_next)[0] @ np.linalg.inv(car.world_T_vehicle(t)[0])
        moved = p_world @ move[:3, :3].T + move[:3, 3]
        np.testing.assert_allclose(flow[on_car], _reproject(moved, pose_next)[on_car], atol=2e-3)
        static_guess = _reproject(p_world, pose_next)
        assert np.abs(flow[on_car] - static_guess[on_car]).max() > 0.3, "the car's own motion is in the flow"


def test_rendered_images_have_texture_and_edges(street: tuple[Trajectory, World]) -> None:
    traj, world = street
    t = traj.t0_ns + 5 * NS
    img = render_camera(world, K, DEFAULT_PLUMB_BOB, W, H, _cam_pose(traj, t), t).intensity
    assert img.dtype == np.float32 and img.shape == (H, W)
    assert img.min() >= 0.0 and img.max() <= 1.0 and img.std() > 0.08
    gx, gy = np.abs(np.diff(img, axis=1)), np.abs(np.diff(img, axis=0))
    assert (gx > 0.05).mean() > 0.01 and (gy > 0.05).mean() > 0.01
    small = np.abs(gx[gx > 1e-4])
    assert np.percentile(small, 50) < 0.05, "smooth gradients too, not only hard edges"
