"""Global-shutter pinhole + plumb_bob camera renderer and rectified depth/flow truth over a `World`.

Pixel centres are at integer coordinates. For the distorted (raw) image each pixel's ray comes from inverting
plumb_bob with Newton's method; for the rectified truth camera rays are K_rect^-1 [u, v, 1]. Ray tables are
computed once per (K, dist, width, height) and cached.

Intensity is linear in [0, 1]: albedo x (ambient + diffuse x max(0, n.sun)) on hits, a sky with a horizon
gradient and clouds (a noise layer 1 km up) on misses above the horizon.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from stages.simulate.kernels import transform_points
from stages.simulate.textures import value_noise
from stages.simulate.world import SUN_DIR_WORLD, World

AMBIENT = 0.38
DIFFUSE = 0.62
FAR_GROUND = 0.3
CLOUD_HEIGHT_M = 1000.0
_RAY_CACHE_SIZE = 16


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply plumb_bob (k1, k2, p1, p2, k3) to undistorted normalized coords xy (N,2) -> (N,2)."""
    k1, k2, p1, p2, k3 = (float(c) for c in _dist5(dist))
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def undistort_normalized(xy_d: np.ndarray, dist: np.ndarray, iterations: int = 30) -> np.ndarray:
    """Invert plumb_bob by Newton's method: distorted normalized coords (N,2) -> undistorted (N,2).

    Raises ValueError if any point does not converge (distortion not invertible there)."""
    k1, k2, p1, p2, k3 = (float(c) for c in _dist5(dist))
    xy = xy_d.astype(np.float64).copy()
    for _ in range(iterations):
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        d_rad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)      # d radial / d r2
        ex = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xy_d[:, 0]
        ey = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - xy_d[:, 1]
        jxx = radial + 2.0 * x * x * d_rad + 2.0 * p1 * y + 6.0 * p2 * x
        jxy = 2.0 * x * y * d_rad + 2.0 * p1 * x + 2.0 * p2 * y
        jyy = radial + 2.0 * y * y * d_rad + 6.0 * p1 * y + 2.0 * p2 * x
        det = jxx * jyy - jxy * jxy
        xy[:, 0] -= (jyy * ex - jxy * ey) / det
        xy[:, 1] -= (jxx * ey - jxy * ex) / det
        if max(np.abs(ex).max(initial=0.0), np.abs(ey).max(initial=0.0)) < 1e-15:
            break
    resid = np.abs(distort_normalized(xy, dist) - xy_d).max(initial=0.0)
    if not np.isfinite(resid) or resid > 1e-9:
        raise ValueError(f"undistort_normalized did not converge (residual {resid:.3g}) for "
                         f"dist={list(dist)}; the distortion is not invertible over this field of view")
    return xy


def project_points(K: np.ndarray, dist: np.ndarray | None, p_cam: np.ndarray) -> np.ndarray:
    """Pixel coords (N,2) of camera-frame points (N,3) (z > 0) through K and optional plumb_bob dist."""
    xy = p_cam[:, :2] / p_cam[:, 2:3]
    if dist is not None:
        xy = distort_normalized(xy, dist)
    return np.stack([K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]], axis=1)


def _dist5(dist: np.ndarray | None) -> np.ndarray:
    d = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
    if len(d) == 4:
        d = np.r_[d, 0.0]
    if len(d) != 5:
        raise ValueError(f"plumb_bob distortion must have 4 or 5 coefficients (k1,k2,p1,p2[,k3]); "
                         f"got {len(d)}")
    return d


def _pixel_grid(width: int, height: int) -> np.ndarray:
    """(H*W,2) float64 pixel-centre coords (u, v), row-major."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    return np.stack([u.ravel(), v.ravel()], axis=1)


@functools.lru_cache(maxsize=_RAY_CACHE_SIZE)
def _ray_table(k_bytes: bytes, dist_bytes: bytes | None, width: int, height: int) -> np.ndarray:
    K = np.frombuffer(k_bytes, np.float64).reshape(3, 3)
    uv = _pixel_grid(width, height)
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    xy = np.stack([x, y], axis=1)
    if dist_bytes is not None:
        xy = undistort_normalized(xy, np.frombuffer(dist_bytes, np.float64))
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    rays.setflags(write=False)
    return rays


def camera_rays(K: np.ndarray, dist: np.ndarray | None, width: int, height: int) -> np.ndarray:
    """(H*W,3) unit ray directions in the camera optical frame for each pixel (row-major), cached.

    dist None means an undistorted (rectified) pinhole camera."""
    K = np.ascontiguousarray(K, np.float64)
    d = None if dist is None else np.ascontiguousarray(_dist5(dist)).tobytes()
    return _ray_table(K.tobytes(), d, int(width), int(height))


@dataclass(frozen=True)
class CameraRender:
    """Rendered raw camera frame: intensity (H,W) float32 in [0,1]; dynamic_mask (H,W) bool (moving vehicle);
    class_id (H,W) int8 (world.CLASS_NAMES index, -1 sky)."""

    intensity: np.ndarray
    dynamic_mask: np.ndarray
    class_id: np.ndarray


class RectifiedTruth(NamedTuple):
    """depth_m (H,W) float32 z-depth, inf where no hit; flow_px (H,W,2) float32 (du, dv) to the next frame,
    NaN where the point is behind the next camera; dynamic_mask (H,W) bool."""

    depth_m: np.ndarray
    flow_px: np.ndarray
    dynamic_mask: np.ndarray


def sky_intensity(dirs_world: np.ndarray) -> np.ndarray:
    """(N,) float32 intensity of rays (N,3 unit) that miss all geometry."""
    dz = dirs_world[:, 2]
    up = dz > 0.01
    out = np.full(len(dz), FAR_GROUND, np.float64)
    if up.any():
        d = dirs_world[up]
        scale = CLOUD_HEIGHT_M / d[:, 2]
        cu, cv = d[:, 0] * scale / 350.0, d[:, 1] * scale / 350.0
        clouds = value_noise(cu, cv, 21) * 0.7 + value_noise(cu * 3.0, cv * 3.0, 22) * 0.3
        base = 0.62 + 0.25 * (1.0 - np.clip(d[:, 2], 0.0, 1.0)) ** 3
        out[up] = base + 0.22 * np.clip(clouds - 0.45, 0.0, None)
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def _cast_camera(world: World, rays_cam: np.ndarray, world_T_cam: np.ndarray, t_ns: int):
    rot = np.ascontiguousarray(np.asarray(world_T_cam, np.float64)[:3, :3])
    dirs_world = transform_points(rays_cam, rot, np.zeros(3))
    return world.cast(world_T_cam[:3, 3], dirs_world, int(t_ns)), dirs_world


def render_camera(world: World, K: np.ndarray, dist: np.ndarray | None, width: int, height: int,
                  world_T_cam: np.ndarray, t_ns: int) -> CameraRender:
    """Raw (distorted) global-shutter image of a camera at pose world_T_cam (optical frame) at time t_ns."""
    rays = camera_rays(K, dist, width, height)
    hits, dirs_world = _cast_camera(world, rays, world_T_cam, t_ns)
    shaded = _shade(hits.albedo, hits.normal_world, SUN_DIR_WORLD)
    miss = ~hits.hit
    if miss.any():
        shaded[miss] = sky_intensity(dirs_world[miss])
    return CameraRender(intensity=shaded.reshape(height, width),
                        dynamic_mask=hits.is_dynamic.reshape(height, width),
                        class_id=hits.class_id.reshape(height, width))


@njit(cache=True)
def _shade(albedo: np.ndarray, normal: np.ndarray, sun: np.ndarray) -> np.ndarray:
    """(N,) float32 albedo x (ambient + diffuse x max(0, n.sun)), clipped to [0, 1]."""
    out = np.empty(len(albedo), np.float32)
    for i in range(len(albedo)):
        lam = max(normal[i, 0] * sun[0] + normal[i, 1] * sun[1] + normal[i, 2] * sun[2], 0.0)
        out[i] = min(max(albedo[i] * (AMBIENT + DIFFUSE * lam), 0.0), 1.0)
    return out


@njit(cache=True)
def _depth_flow(points: np.ndarray, dirs_world: np.ndarray, range_m: np.ndarray, ray_z: np.ndarray,
                vehicle: np.ndarray, moves: np.ndarray, next_T_world: np.ndarray, K: np.ndarray,
                width: int) -> tuple[np.ndarray, np.ndarray]:
    """Depth (N,) and forward flow (N,2) float32: hit points (moved by moves[vehicle] where vehicle >= 0)
    or, for misses, directions at infinity, projected into the next camera."""
    n = len(range_m)
    depth = np.empty(n, np.float32)
    flow = np.empty((n, 2), np.float32)
    q = np.empty(3)
    p = np.empty(3)
    for i in range(n):
        hit = np.isfinite(range_m[i])
        depth[i] = range_m[i] * ray_z[i] if hit else np.inf
        if hit:
            k = vehicle[i]
            for r in range(3):
                q[r] = points[i, r]
            if k >= 0:
                for r in range(3):
                    p[r] = (moves[k, r, 0] * q[0] + moves[k, r, 1] * q[1] + moves[k, r, 2] * q[2]
                            + moves[k, r, 3])
                for r in range(3):
                    q[r] = p[r]
        else:
            for r in range(3):
                q[r] = dirs_world[i, r]
        t = 1.0 if hit else 0.0
        for r in range(3):
            p[r] = (next_T_world[r, 0] * q[0] + next_T_world[r, 1] * q[1] + next_T_world[r, 2] * q[2]
                    + t * next_T_world[r, 3])
        if p[2] <= 1e-9:
            flow[i, 0] = np.nan
            flow[i, 1] = np.nan
            continue
        x, y = p[0] / p[2], p[1] / p[2]
        flow[i, 0] = K[0, 0] * x + K[0, 1] * y + K[0, 2] - (i % width)
        flow[i, 1] = K[1, 1] * y + K[1, 2] - (i // width)
    return depth, flow


def render_rectified_truth(world: World, K_rect: np.ndarray, width: int, height: int, world_T_cam: np.ndarray,
                           t_ns: int, world_T_cam_next: np.ndarray, t_next_ns: int) -> RectifiedTruth:
    """Depth, forward optical flow (to the camera at world_T_cam_next, t_next_ns) and dynamic mask in the
    rectified pinhole camera K_rect. Moving vehicles' points move with their vehicle; sky pixels get the
    rotation-only flow of their direction at infinity."""
    rays = camera_rays(K_rect, None, width, height)
    hits, dirs_world = _cast_camera(world, rays, world_T_cam, t_ns)
    vehicle = np.full(len(rays), -1, np.int64)
    moves = np.zeros((max(len(world.vehicles), 1), 4, 4))
    for k, veh in enumerate(world.vehicles):
        vehicle[hits.object_id == veh.object_id] = k
        moves[k] = veh.world_T_vehicle(int(t_next_ns))[0] @ np.linalg.inv(veh.world_T_vehicle(int(t_ns))[0])
    next_T_world = np.linalg.inv(np.asarray(world_T_cam_next, np.float64))
    depth, flow = _depth_flow(hits.point_world, dirs_world, hits.range_m, np.ascontiguousarray(rays[:, 2]),
                              vehicle, moves, next_T_world, np.asarray(K_rect, np.float64), int(width))
    return RectifiedTruth(depth_m=depth.reshape(height, width), flow_px=flow.reshape(height, width, 2),
                          dynamic_mask=hits.is_dynamic.reshape(height, width))
