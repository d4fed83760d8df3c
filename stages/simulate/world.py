"""The simulated world and its exact per-ray-time ray caster (open3d RaycastingScene).

A `World` is one static triangle mesh (`stages.simulate.mesh`, built by the street generator
`stages.simulate.street`) plus moving vehicles (`stages.simulate.vehicles`), each a mesh in its own vehicle frame
(x forward, y left, z up, origin on the ground at the car's centre) with a pose function of time. `World.cast`
transforms each ray into a vehicle's frame at that ray's own time and keeps the nearer of the static and vehicle
hits: exact for rolling-shutter LiDAR. The albedo at a hit is the triangle's base albedo times its procedural
texture (`stages.simulate.textures`) at the hit's texture coordinates.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from stages.simulate.mesh import MeshArrays
from stages.simulate.street import build_street
from stages.simulate.textures import texture_value
from stages.simulate.vehicles import MovingVehicle

if TYPE_CHECKING:
    from stages.simulate.trajectory import Trajectory

log = logging.getLogger(__name__)

SUN_DIR_WORLD = np.array([0.45, -0.35, 0.82]) / np.linalg.norm([0.45, -0.35, 0.82])


@dataclass(frozen=True)
class Hits:
    """Ray-cast results for N rays. Misses: range_m inf, point_world NaN, albedo 0, normal 0, ids -1."""

    range_m: np.ndarray        # (N,) float64 metric distance along the ray
    point_world: np.ndarray    # (N,3) float64
    albedo: np.ndarray         # (N,) float32 in [0, 1]
    normal_world: np.ndarray   # (N,3) float32 unit normal facing the ray origin
    is_dynamic: np.ndarray     # (N,) bool, hit a moving vehicle
    object_id: np.ndarray      # (N,) int32
    class_id: np.ndarray       # (N,) int8, index into CLASS_NAMES

    @property
    def hit(self) -> np.ndarray:
        return np.isfinite(self.range_m)


def _scene(mesh: MeshArrays, nthreads: int):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene(nthreads=nthreads)
    scene.add_triangles(o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor.from_numpy(np.ascontiguousarray(mesh.triangles, np.uint32)))
    return scene


class World:
    """Static mesh + moving vehicles; `cast` gives exact first hits for rays with per-ray times."""

    def __init__(self, static_mesh: MeshArrays, vehicles: Sequence[MovingVehicle] = (), nthreads: int = 0,
                 seed: int = 0) -> None:
        self.static_mesh = static_mesh
        self.vehicles = list(vehicles)
        self.nthreads = int(nthreads)
        self.seed = int(seed)
        self._scenes: tuple | None = None
        self._vehicle_center = [_bbox_center(v.mesh) for v in self.vehicles]
        self._vehicle_radius = [float(np.linalg.norm(v.mesh.vertices - c, axis=1).max())
                                for v, c in zip(self.vehicles, self._vehicle_center)]
        meshes = [static_mesh] + [v.mesh for v in self.vehicles]
        # Triangle attributes of all meshes concatenated; vehicle k's triangles start at _tri_offset[k + 1].
        self._tri_offset = np.cumsum([0] + [mm.n_triangles for mm in meshes])
        self._all = MeshArrays(
            vertices=np.zeros((0, 3)), triangles=np.zeros((0, 3), np.int32),
            albedo=np.concatenate([mm.albedo for mm in meshes]),
            texture=np.concatenate([mm.texture for mm in meshes]),
            uv=np.concatenate([mm.uv for mm in meshes]),
            object_id=np.concatenate([mm.object_id for mm in meshes]),
            class_id=np.concatenate([mm.class_id for mm in meshes]))

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_scenes"] = None      # open3d scenes are rebuilt lazily after unpickling (dask workers)
        return state

    @property
    def n_triangles(self) -> int:
        return self.static_mesh.n_triangles + sum(v.mesh.n_triangles for v in self.vehicles)

    def _get_scenes(self) -> tuple:
        if self._scenes is None:
            self._scenes = (_scene(self.static_mesh, self.nthreads),
                            [_scene(v.mesh, self.nthreads) for v in self.vehicles])
        return self._scenes

    @classmethod
    def build(cls, seed: int, trajectory: Trajectory, n_moving: int = 2, nthreads: int = 0) -> World:
        """Procedural street along the trajectory's path; n_moving 1 (crossing car) or 2 (+ oncoming car)."""
        if n_moving not in (1, 2):
            raise ValueError(f"World.build n_moving={n_moving} is not supported; use 1 (crossing car) or 2 "
                             "(crossing + oncoming)")
        static, vehicles = build_street(np.random.default_rng(seed), trajectory, n_moving)
        world = cls(static, vehicles, nthreads=nthreads, seed=seed)
        log.info("world seed=%d: %d static triangles, %d moving vehicles", seed, static.n_triangles,
                 len(vehicles))
        return world

    def dynamic_object_poses(self, t_ns: np.ndarray | int) -> dict[int, np.ndarray]:
        """object_id -> (N,4,4) world_T_vehicle at the given times."""
        return {v.object_id: v.world_T_vehicle(t_ns) for v in self.vehicles}

    def vehicle_by_id(self, object_id: int) -> MovingVehicle:
        for v in self.vehicles:
            if v.object_id == object_id:
                return v
        ids = [v.object_id for v in self.vehicles]
        raise KeyError(f"no moving vehicle with object_id={object_id}; the world's vehicle ids are {ids}")

    def cast(self, origins_world: np.ndarray, dirs_world: np.ndarray, t_ns: np.ndarray | int) -> Hits:
        """First hits of N rays at int64 main-clock time(s) t_ns (scalar, or (N,) per-ray times).

        origins_world (N,3) or (3,) for a shared origin; dirs_world (N,3), any non-zero length."""
        import open3d as o3d

        dirs_in = np.ascontiguousarray(dirs_world, np.float64)
        n = len(dirs_in)
        origins = np.ascontiguousarray(origins_world, np.float64).reshape(-1, 3)
        if len(origins) not in (1, n):
            raise ValueError(f"World.cast origins_world has {len(origins)} rows for {n} dirs; "
                             f"pass (3,) or ({n},3)")
        dirs, rays = _pack_rays(origins, dirs_in)
        static_scene, vehicle_scenes = self._get_scenes()
        res = static_scene.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=self.nthreads)
        t_hit = res["t_hit"].numpy()
        gprim = res["primitive_ids"].numpy().astype(np.int64)
        bary = res["primitive_uvs"].numpy()
        normal = res["primitive_normals"].numpy()
        per_ray_t = np.ndim(t_ns) > 0
        if per_ray_t:
            t_arr = np.broadcast_to(np.asarray(t_ns, np.int64), (n,))
            uniq, inv = np.unique(t_arr, return_inverse=True)
        for k, (veh, vscene) in enumerate(zip(self.vehicles, vehicle_scenes)):
            poses = veh.world_T_vehicle(uniq if per_ray_t else int(t_ns))
            centers = poses[:, :3, 3] + np.einsum("nij,j->ni", poses[:, :3, :3], self._vehicle_center[k])
            cand = self._sphere_candidates(origins, dirs, centers[inv] if per_ray_t else centers, t_hit, k)
            if not cand.any():
                continue
            idx = np.flatnonzero(cand)
            pk = poses[inv[idx]] if per_ray_t else np.broadcast_to(poses, (len(idx), 4, 4))
            rot = pk[:, :3, :3]
            o_sel = origins[idx] if len(origins) == n else np.broadcast_to(origins, (len(idx), 3))
            vr = np.empty((len(idx), 6), np.float32)
            vr[:, :3] = np.einsum("nji,nj->ni", rot, o_sel - pk[:, :3, 3])
            vr[:, 3:] = np.einsum("nji,nj->ni", rot, dirs[idx])
            vres = vscene.cast_rays(o3d.core.Tensor.from_numpy(vr), nthreads=self.nthreads)
            vt = vres["t_hit"].numpy()
            closer = vt < t_hit[idx]
            if not closer.any():
                continue
            sel = idx[closer]
            t_hit[sel] = vt[closer]
            gprim[sel] = vres["primitive_ids"].numpy()[closer].astype(np.int64) + self._tri_offset[k + 1]
            bary[sel] = vres["primitive_uvs"].numpy()[closer]
            normal[sel] = np.einsum("nij,nj->ni", rot[closer], vres["primitive_normals"].numpy()[closer])
        is_dyn = gprim >= self._tri_offset[1]
        is_dyn &= np.isfinite(t_hit)
        out_r = np.empty(n, np.float64)
        out_p = np.empty((n, 3), np.float64)
        out_a = np.empty(n, np.float32)
        out_n = np.empty((n, 3), np.float32)
        out_o = np.empty(n, np.int32)
        out_c = np.empty(n, np.int8)
        m = self._all
        _compose_kernel(np.broadcast_to(origins, (n, 3)), dirs, t_hit, gprim, bary, normal, m.uv, m.albedo,
                        m.texture, m.object_id, m.class_id, out_r, out_p, out_a, out_n, out_o, out_c)
        return Hits(range_m=out_r, point_world=out_p, albedo=out_a, normal_world=out_n, is_dynamic=is_dyn,
                    object_id=out_o, class_id=out_c)

    def _sphere_candidates(self, origins: np.ndarray, dirs: np.ndarray, centers: np.ndarray,
                           t_hit: np.ndarray, k: int) -> np.ndarray:
        """Rays whose line passes within vehicle k's bounding sphere before the static hit."""
        return _sphere_mask(origins, dirs, np.ascontiguousarray(centers), t_hit, self._vehicle_radius[k])


def _bbox_center(mesh: MeshArrays) -> np.ndarray:
    return 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0))


@njit(cache=True)
def _pack_rays(origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (N,3) float64 and open3d rays (N,6) float32 from origins (1|N,3) and dirs (N,3)."""
    n = dirs.shape[0]
    single = origins.shape[0] == 1
    unit = np.empty((n, 3))
    rays = np.empty((n, 6), np.float32)
    for i in range(n):
        norm = np.sqrt(dirs[i, 0] ** 2 + dirs[i, 1] ** 2 + dirs[i, 2] ** 2)
        j = 0 if single else i
        for k in range(3):
            unit[i, k] = dirs[i, k] / norm
            rays[i, k] = origins[j, k]
            rays[i, 3 + k] = unit[i, k]
    return unit, rays


@njit(cache=True)
def _sphere_mask(origins: np.ndarray, dirs: np.ndarray, centers: np.ndarray, t_hit: np.ndarray,
                 radius: float) -> np.ndarray:
    """(N,) bool: unit rays (origins, centers: 1 or N rows) passing within `radius` of the centre, in front of
    the origin and not behind the static hit t_hit."""
    n = dirs.shape[0]
    out = np.empty(n, np.bool_)
    r2 = radius * radius
    for i in range(n):
        j = 0 if origins.shape[0] == 1 else i
        c = 0 if centers.shape[0] == 1 else i
        wx = centers[c, 0] - origins[j, 0]
        wy = centers[c, 1] - origins[j, 1]
        wz = centers[c, 2] - origins[j, 2]
        tca = wx * dirs[i, 0] + wy * dirs[i, 1] + wz * dirs[i, 2]
        d2 = wx * wx + wy * wy + wz * wz - tca * tca
        out[i] = d2 <= r2 and tca + radius > 0.0 and tca - radius < t_hit[i]
    return out


@njit(cache=True)
def _compose_kernel(origins: np.ndarray, dirs: np.ndarray, t_hit: np.ndarray, gprim: np.ndarray,
                    bary: np.ndarray, normal: np.ndarray, uv: np.ndarray, albedo: np.ndarray,
                    texture: np.ndarray, object_id: np.ndarray, class_id: np.ndarray, rng_out: np.ndarray,
                    pt_out: np.ndarray, alb_out: np.ndarray, nrm_out: np.ndarray, obj_out: np.ndarray,
                    cls_out: np.ndarray) -> None:
    """Hit attributes per ray (outputs *_out); gprim indexes the concatenated triangle tables."""
    for i in range(len(t_hit)):
        t = t_hit[i]
        if not np.isfinite(t):
            rng_out[i] = np.inf
            for k in range(3):
                pt_out[i, k] = np.nan
                nrm_out[i, k] = 0.0
            alb_out[i] = 0.0
            obj_out[i] = -1
            cls_out[i] = -1
            continue
        g = gprim[i]
        a, b = bary[i, 0], bary[i, 1]
        w0 = 1.0 - a - b
        u = w0 * uv[g, 0, 0] + a * uv[g, 1, 0] + b * uv[g, 2, 0]
        v = w0 * uv[g, 0, 1] + a * uv[g, 1, 1] + b * uv[g, 2, 1]
        alb = albedo[g] * texture_value(texture[g], u, v)
        alb_out[i] = min(max(alb, 0.0), 1.0)
        dot = normal[i, 0] * dirs[i, 0] + normal[i, 1] * dirs[i, 1] + normal[i, 2] * dirs[i, 2]
        sgn = -1.0 if dot > 0 else 1.0
        rng_out[i] = t
        for k in range(3):
            pt_out[i, k] = origins[i, k] + t * dirs[i, k]
            nrm_out[i, k] = sgn * normal[i, k]
        obj_out[i] = object_id[g]
        cls_out[i] = class_id[g]
