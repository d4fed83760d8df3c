"""Offline refinement: each scan registered to the local map of its window (past and future scans).

One pass (`refine_pass`): with the current trajectory, every scan is deskewed per point (its points moved from
the body pose at their own time to the body pose at the scan's reference time), downsampled to
`refine_voxel_m`. Scan i is then registered (Open3D point-to-plane ICP, Tukey-robust, gate `refine_max_corr_m`)
to its local map: the union of scans i-w..i+w (i excluded) placed with the current poses, downsampled again,
with normals estimated on the map (single-scan normals are too noisy: 3 mm vs 0.4 mm pose error at a perfect
start on the mini sequence). The result replaces pose i. All scans are registered against the same (previous)
poses, so the pass does not depend on the order. Memory holds the window's clouds only (`WindowCache`).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from stages.odometry.deskew import deskew_by_time
from stages.odometry.points import ScanPoints
from stages.odometry.se3 import inv, se3_exp, se3_log
from stages.odometry.trajectory import Trajectory

NORMAL_RADIUS_M = 1.0
NORMAL_MAX_NN = 20


@dataclass(frozen=True)
class BodyCloud:
    """A deskewed, downsampled scan in the body frame at its reference time: points (M,3) float64 m."""

    points: np.ndarray


def deskew_to_body(points: ScanPoints, traj: Trajectory, body_T_lidar: np.ndarray, t_ref_ns: int) -> np.ndarray:
    """(N,3) body-frame points at t_ref_ns: ref_T_t = inv(world_T_body(t_ref)) world_T_body(t), per column."""
    ref_inv = inv(traj.poses_at(np.array([t_ref_ns]))[0])
    lidar = points.xyz @ body_T_lidar[:3, :3].T + body_T_lidar[:3, 3]
    return deskew_by_time(lidar, points.t_ns, lambda t: ref_inv @ traj.poses_at(t))


def body_cloud(xyz_body: np.ndarray, voxel_m: float) -> BodyCloud:
    """Voxel-downsample a body-frame cloud (Open3D, voxel centroids)."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(xyz_body)))
    return BodyCloud(np.asarray(pc.voxel_down_sample(voxel_m).points).copy())


class WindowCache:
    """Body clouds by scan position, built on demand by `make(position)`, at most `size` kept (LRU)."""

    def __init__(self, make: Callable[[int], BodyCloud], size: int) -> None:
        self.make, self.size = make, size
        self._items: OrderedDict[int, BodyCloud] = OrderedDict()

    def __getitem__(self, pos: int) -> BodyCloud:
        if pos in self._items:
            self._items.move_to_end(pos)
            return self._items[pos]
        item = self.make(pos)
        self._items[pos] = item
        while len(self._items) > self.size:
            self._items.popitem(last=False)
        return item


def register_to_window(pos: int, poses: np.ndarray, cache: WindowCache, window: int, voxel_m: float,
                       max_corr_m: float, iterations: int) -> tuple[np.ndarray, float]:
    """New world_T_body of scan `pos` against scans pos-window..pos+window (itself left out), and the fitness
    (fraction of its points with a correspondence)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    n = poses.shape[0]
    pts = []
    for j in range(max(0, pos - window), min(n, pos + window + 1)):
        if j != pos:
            pts.append(cache[j].points @ poses[j, :3, :3].T + poses[j, :3, 3])
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(pts))).voxel_down_sample(voxel_m)
    target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS_M, max_nn=NORMAL_MAX_NN))
    src = cache[pos]
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src.points))
    est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=max_corr_m / 2))
    result = reg.registration_icp(source, target, max_corr_m, poses[pos], est,
                                  reg.ICPConvergenceCriteria(1e-7, 1e-7, iterations))
    return np.asarray(result.transformation), float(result.fitness)


def refine_pass(t_ref_ns: np.ndarray, poses: np.ndarray, read_points: Callable[[int], ScanPoints],
                body_T_lidar: np.ndarray, window: int, voxel_m: float, max_corr_m: float,
                iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """One refinement pass over every scan: new (N,4,4) world_T_body and (N,) fitness (see the module docstring).

    read_points(pos) gives scan position pos's points; t_ref_ns (N,) its reference times; poses (N,4,4)."""
    traj = extended(Trajectory(t_ref_ns, poses))

    def make(pos: int) -> BodyCloud:
        pts = read_points(pos)
        return body_cloud(deskew_to_body(pts, traj, body_T_lidar, int(t_ref_ns[pos])), voxel_m)

    cache = WindowCache(make, 2 * window + 2)
    out = poses.copy()
    fitness = np.zeros(poses.shape[0])
    for pos in range(poses.shape[0]):
        out[pos], fitness[pos] = register_to_window(pos, poses, cache, window, voxel_m, max_corr_m, iterations)
    return out, fitness


def extended(traj: Trajectory, margin_ns: int = 200_000_000) -> Trajectory:
    """The trajectory with one extra knot `margin_ns` before its first and after its last, on the end
    intervals' twists (constant-velocity extrapolation, so a first scan's earlier points can be deskewed)."""
    t, P = traj.t_ns, traj.world_T_body

    def step(a: np.ndarray, b: np.ndarray, dt_ab: float, dt_new: float) -> np.ndarray:
        xi = se3_log((inv(a) @ b)[None])[0] / dt_ab
        return np.asarray(b @ se3_exp((xi * dt_new)[None])[0])

    first = step(P[1], P[0], float(t[1] - t[0]), float(margin_ns))
    last = step(P[-2], P[-1], float(t[-1] - t[-2]), float(margin_ns))
    return Trajectory(np.concatenate([[t[0] - margin_ns], t, [t[-1] + margin_ns]]),
                      np.concatenate([first[None], P, last[None]]))
