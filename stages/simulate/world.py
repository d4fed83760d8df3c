"""Procedural, seeded 3-D street world and an exact per-ray-time ray caster (open3d RaycastingScene).

The static world is one triangle mesh (road with lane markings, curbs and sidewalks, a cross street,
building facades with windows, poles with lamp arms and signs, trees and hedges, parked cars, a ground plane).
Each triangle carries a base albedo, a procedural texture id, per-corner texture coordinates in metres, an
object id and a class id; the albedo at a hit is base x texture(uv), so cameras and event cameras see edges
and gradients.

Moving vehicles are separate meshes in their own vehicle frame (x forward, y left, z up, origin on the ground
at the car's centre) with a pose function of time. `World.cast` transforms each ray into a vehicle's frame at
that ray's own time and keeps the nearer of the static and vehicle hits: exact for rolling-shutter LiDAR.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:
    from stages.simulate.trajectory import Trajectory

log = logging.getLogger(__name__)

CLASS_NAMES = ("ground", "road", "lane_marking", "curb", "sidewalk", "building", "pole", "vegetation",
               "parked_car", "moving_vehicle")
CLASS_ID = {name: i for i, name in enumerate(CLASS_NAMES)}

TEX_FLAT, TEX_ASPHALT, TEX_FACADE, TEX_PANELS, TEX_FOLIAGE, TEX_PAVING, TEX_GRASS, TEX_CAR = range(8)

# Street cross-section: lateral offsets (m) from the ego path (centre of the ego's right-hand lane), +left.
LANE_W = 3.5
ROAD_RIGHT = -LANE_W / 2 - 2.5          # right parking lane outer edge
ROAD_LEFT = LANE_W * 1.5 + 2.5          # left parking lane outer edge
SIDEWALK_W = 3.5
CURB_H = 0.15
GROUND_Z = -0.02
CROSS_HALF_W = 4.5                      # cross street half width (m)
SUN_DIR_WORLD = np.array([0.45, -0.35, 0.82]) / np.linalg.norm([0.45, -0.35, 0.82])
NS_PER_S = 1_000_000_000


@dataclass
class MeshArrays:
    """Triangle mesh with per-triangle material: vertices (V,3) f64, triangles (T,3) int32, albedo (T,)
    f32, texture (T,) int8, uv (T,3,2) f32 per-corner texture coords (m), object_id (T,) int32, class_id (T,)
    int8."""

    vertices: np.ndarray
    triangles: np.ndarray
    albedo: np.ndarray
    texture: np.ndarray
    uv: np.ndarray
    object_id: np.ndarray
    class_id: np.ndarray

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)


class MeshBuilder:
    """Accumulates planar quads, boxes, prisms and spheres into one MeshArrays."""

    def __init__(self) -> None:
        self._v: list[np.ndarray] = []
        self._t: list[np.ndarray] = []
        self._attr: list[tuple[float, int, int, int, int]] = []
        self._uv: list[np.ndarray] = []
        self._nv = 0

    def triangles(self, verts: np.ndarray, tris: np.ndarray, uv: np.ndarray, albedo: float, tex: int,
                  obj: int, cls: int) -> None:
        """Add triangles: verts (V,3), tris (T,3) local indices, uv (V,2) per-vertex texture coords (m)."""
        self._v.append(np.asarray(verts, np.float64))
        self._t.append(np.asarray(tris, np.int64) + self._nv)
        self._uv.append(np.asarray(uv, np.float64)[np.asarray(tris)])
        self._attr.append((albedo, tex, obj, cls, len(tris)))
        self._nv += len(verts)

    def quad(self, p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, p3: np.ndarray, albedo: float, tex: int,
             obj: int, cls: int, uv0: tuple[float, float] = (0.0, 0.0), v_is_z: bool = False) -> None:
        """Planar quad p0-p1-p2-p3; u runs along p0->p1, v along p0->p3 (or world z when v_is_z)."""
        pts = np.array([p0, p1, p2, p3], np.float64)
        eu = pts[1] - pts[0]
        eu /= max(np.linalg.norm(eu), 1e-12)
        if v_is_z:
            uv = np.stack([(pts - pts[0]) @ eu + uv0[0], pts[:, 2] + uv0[1]], axis=1)
        else:
            ev = pts[3] - pts[0]
            ev = ev - (ev @ eu) * eu
            ev /= max(np.linalg.norm(ev), 1e-12)
            uv = np.stack([(pts - pts[0]) @ eu + uv0[0], (pts - pts[0]) @ ev + uv0[1]], axis=1)
        self.triangles(pts, np.array([[0, 1, 2], [0, 2, 3]]), uv, albedo, tex, obj, cls)

    def box(self, center_xy: np.ndarray, z0: float, z1: float, length: float, width: float, yaw: float,
            albedo: float, tex: int, obj: int, cls: int, top_tex: int | None = None,
            top_albedo: float | None = None) -> None:
        """Upright box (no bottom face), footprint length x width centred at center_xy, rotated by yaw."""
        corners = _footprint(center_xy, length, width, yaw)
        for i in range(4):
            a, b = corners[i], corners[(i + 1) % 4]
            self.quad(np.r_[a, z0], np.r_[b, z0], np.r_[b, z1], np.r_[a, z1], albedo, tex, obj, cls,
                      uv0=(float(i * 1000.0), 0.0), v_is_z=True)
        t = corners
        self.quad(np.r_[t[0], z1], np.r_[t[1], z1], np.r_[t[2], z1], np.r_[t[3], z1],
                  albedo if top_albedo is None else top_albedo, tex if top_tex is None else top_tex, obj, cls)

    def frustum(self, center_xy: np.ndarray, z0: float, z1: float, length: float, width: float, yaw: float,
                top_scale: tuple[float, float], albedo: float, tex: int, obj: int, cls: int) -> None:
        """Box whose top face is scaled by top_scale (car cabins)."""
        bottom = _footprint(center_xy, length, width, yaw)
        top = _scaled_quad(bottom, top_scale)
        for i in range(4):
            j = (i + 1) % 4
            self.quad(np.r_[bottom[i], z0], np.r_[bottom[j], z0], np.r_[top[j], z1], np.r_[top[i], z1],
                      albedo, tex, obj, cls, uv0=(float(i * 1000.0), 0.0), v_is_z=True)
        self.quad(np.r_[top[0], z1], np.r_[top[1], z1], np.r_[top[2], z1], np.r_[top[3], z1], albedo, tex,
                  obj, cls)

    def prism(self, center_xy: np.ndarray, z0: float, z1: float, radius: float, sides: int, albedo: float,
              tex: int, obj: int, cls: int) -> None:
        """Upright regular prism (poles, trunks) with a top cap."""
        ang = np.arange(sides) * 2 * np.pi / sides
        ring = center_xy + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        for i in range(sides):
            a, b = ring[i], ring[(i + 1) % sides]
            self.quad(np.r_[a, z0], np.r_[b, z0], np.r_[b, z1], np.r_[a, z1], albedo, tex, obj, cls,
                      v_is_z=True)
        top = np.concatenate([np.r_[center_xy, z1][None], np.c_[ring, np.full(sides, z1)]])
        tris = np.array([[0, 1 + i, 1 + (i + 1) % sides] for i in range(sides)])
        self.triangles(top, tris, top[:, :2], albedo, tex, obj, cls)

    def blob(self, center: np.ndarray, radii: np.ndarray, albedo: float, tex: int, obj: int, cls: int,
             rng: np.random.Generator) -> None:
        """Lumpy icosahedron (tree crowns), radii (3,) per axis with +-15 % per-vertex jitter."""
        v, f = _icosahedron()
        v = v * radii * rng.uniform(0.85, 1.15, size=(len(v), 1)) + center
        uv = np.stack([v[:, 0] + v[:, 2], v[:, 1] - v[:, 2]], axis=1)
        self.triangles(v, f, uv, albedo, tex, obj, cls)

    def build(self) -> MeshArrays:
        counts = np.array([a[4] for a in self._attr])
        attr = np.array([a[:4] for a in self._attr], np.float64)
        return MeshArrays(
            vertices=np.concatenate(self._v), triangles=np.concatenate(self._t).astype(np.int32),
            albedo=np.repeat(attr[:, 0], counts).astype(np.float32),
            texture=np.repeat(attr[:, 1], counts).astype(np.int8),
            uv=np.concatenate(self._uv).astype(np.float32),
            object_id=np.repeat(attr[:, 2], counts).astype(np.int32),
            class_id=np.repeat(attr[:, 3], counts).astype(np.int8))


def _footprint(center_xy: np.ndarray, length: float, width: float, yaw: float) -> np.ndarray:
    """(4,2) corners counter-clockwise of a length (along yaw) x width rectangle."""
    c, s = np.cos(yaw), np.sin(yaw)
    ex, ey = np.array([c, s]) * length / 2, np.array([-s, c]) * width / 2
    return np.stack([center_xy - ex - ey, center_xy + ex - ey, center_xy + ex + ey, center_xy - ex + ey])


def _scaled_quad(corners: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """Rectangle corners (4,2) scaled about their centre by (along first edge, along second edge)."""
    ex = (corners[1] - corners[0]) / 2
    ey = (corners[3] - corners[0]) / 2
    mid = corners.mean(axis=0)
    return np.stack([mid - ex * scale[0] - ey * scale[1], mid + ex * scale[0] - ey * scale[1],
                     mid + ex * scale[0] + ey * scale[1], mid - ex * scale[0] + ey * scale[1]])


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    p = (1 + 5**0.5) / 2
    v = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p], [0, -1, -p],
                  [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    return v, f


def car_mesh(length: float = 4.4, width: float = 1.8, albedo: float = 0.6, obj: int = 0,
             cls: int = CLASS_ID["parked_car"], center_xy: np.ndarray | None = None, yaw: float = 0.0,
             builder: MeshBuilder | None = None) -> MeshBuilder:
    """Box-ish car (body, tapered glass cabin, four wheels) on z=0, centred at center_xy, facing yaw."""
    b = MeshBuilder() if builder is None else builder
    c = np.zeros(2) if center_xy is None else np.asarray(center_xy, np.float64)
    fwd, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    b.box(c, 0.32, 1.02, length, width, yaw, albedo, TEX_CAR, obj, cls)
    b.frustum(c - fwd * 0.25 * length / 4.4, 1.02, 1.50, 0.56 * length, 0.94 * width, yaw, (0.78, 0.85),
              0.07, TEX_FLAT, obj, cls)
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            wc = c + fwd * sx * 0.32 * length + left * sy * (width / 2 - 0.14)
            b.box(wc, 0.0, 0.66, 0.66, 0.26, yaw, 0.05, TEX_FLAT, obj, cls)
    return b


@dataclass(frozen=True)
class MovingVehicle:
    """A car driving along a polyline at constant speed: s(t) = s_ref_m + speed_mps * (t - t_ref_ns), clipped.

    path_xy (M,2) world polyline it drives along (direction of travel = increasing index)."""

    object_id: int
    mesh: MeshArrays
    path_xy: np.ndarray
    speed_mps: float
    t_ref_ns: int
    s_ref_m: float
    path_s: np.ndarray = field(init=False)
    heading_at_vertex: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        seg = np.diff(self.path_xy, axis=0)
        object.__setattr__(self, "path_s", np.r_[0.0, np.cumsum(np.linalg.norm(seg, axis=1))])
        seg_h = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        vh = np.r_[seg_h[0], 0.5 * (seg_h[1:] + seg_h[:-1]), seg_h[-1]]
        object.__setattr__(self, "heading_at_vertex", vh)

    def _s(self, t_ns: np.ndarray | int) -> np.ndarray:
        dt_ns = np.atleast_1d(np.asarray(t_ns, np.int64)) - np.int64(self.t_ref_ns)
        dt = dt_ns.astype(np.float64) / NS_PER_S
        return np.clip(self.s_ref_m + self.speed_mps * dt, 0.0, self.path_s[-1])

    def world_T_vehicle(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,4,4) pose of the vehicle frame in the world at int64 ns times."""
        s = self._s(t_ns)
        x = np.interp(s, self.path_s, self.path_xy[:, 0])
        y = np.interp(s, self.path_s, self.path_xy[:, 1])
        h = np.interp(s, self.path_s, self.heading_at_vertex)
        out = np.zeros((len(s), 4, 4))
        out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = np.cos(h), -np.sin(h), np.sin(h), np.cos(h)
        out[:, 2, 2] = out[:, 3, 3] = 1.0
        out[:, 0, 3], out[:, 1, 3] = x, y
        return out

    def velocity_world_mps(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,3) world velocity (zero where clipped at the polyline ends)."""
        s = self._s(t_ns)
        moving = (s > 0.0) & (s < self.path_s[-1])
        seg = np.clip(np.searchsorted(self.path_s, s, side="right") - 1, 0, len(self.path_s) - 2)
        d = np.diff(self.path_xy, axis=0)[seg]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        v = np.zeros((len(s), 3))
        v[:, :2] = d * self.speed_mps * moving[:, None]
        return v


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
        static, vehicles = _StreetBuilder(np.random.default_rng(seed), trajectory, n_moving).build()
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


# ---------------------------------------------------------------------------------------------- textures
@njit(cache=True)
def _hash01(ix: int | np.integer, iy: int | np.integer, salt: int) -> float:
    """Deterministic lattice hash -> [0, 1)."""
    h = (ix * 374761393 + iy * 668265263 + salt * 1442695041) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return h / 4294967296.0


@njit(cache=True)
def _noise(u: float, v: float, salt: int) -> float:
    """Smooth lattice value noise in [0, 1] with unit cell size."""
    fu0, fv0 = np.floor(u), np.floor(v)
    iu, iv = np.int64(fu0), np.int64(fv0)
    fu, fv = u - fu0, v - fv0
    fu, fv = fu * fu * (3.0 - 2.0 * fu), fv * fv * (3.0 - 2.0 * fv)
    a, b = _hash01(iu, iv, salt), _hash01(iu + 1, iv, salt)
    c, d = _hash01(iu, iv + 1, salt), _hash01(iu + 1, iv + 1, salt)
    return (a + (b - a) * fu) * (1.0 - fv) + (c + (d - c) * fu) * fv


@njit(cache=True)
def _fmod(x: float, p: float) -> float:
    return x - p * np.floor(x / p)


@njit(cache=True)
def _line(x: float, pitch: float, width: float) -> bool:
    f = _fmod(x, pitch)
    return f < width or f > pitch - width


@njit(cache=True)
def _texture(tex: int, u: float, v: float) -> float:
    """Albedo multiplier of procedural texture `tex` at texture coords (u, v) in metres."""
    if tex == TEX_ASPHALT:
        return 0.85 + 0.3 * (_noise(u * 0.35, v * 0.35, 1) - 0.5) + 0.2 * (_noise(u * 2.5, v * 2.5, 2)
                                                                          - 0.5)
    if tex == TEX_FACADE:
        fu, fv = _fmod(u, 2.8), _fmod(v, 3.2)
        if v < 3.2:
            window = 0.25 < fu < 2.55 and 0.5 < fv < 2.7
        else:
            window = 0.6 < fu < 2.2 and 0.9 < fv < 2.5
        if window:
            return 0.25 + 0.35 * _hash01(np.int64(np.floor(u / 2.8)), np.int64(np.floor(v / 3.2)), 3)
        if v >= 3.2 and 0.75 < fv < 0.9:
            return 0.7
        return 0.92 + 0.16 * (_noise(u * 0.8, v * 0.8, 4) - 0.5)
    if tex == TEX_PANELS:
        if _line(u, 1.5, 0.04) or _line(v + 0.375 * (np.floor(u / 1.5) % 2.0), 0.75, 0.04):
            return 0.45
        return 0.9 + 0.2 * (_noise(u * 0.6, v * 0.6, 5) - 0.5)
    if tex == TEX_FOLIAGE:
        return 0.65 + 0.5 * (_noise(u * 1.7, v * 1.7, 6) - 0.5) + 0.3 * (_noise(u * 5.0, v * 5.0, 7)
                                                                        - 0.5)
    if tex == TEX_PAVING:
        if _line(u, 1.0, 0.025) or _line(v, 1.0, 0.025):
            return 0.55
        return 0.9 + 0.2 * (_hash01(np.int64(np.floor(u)), np.int64(np.floor(v)), 8) - 0.5)
    if tex == TEX_GRASS:
        return 0.8 + 0.4 * (_noise(u * 0.25, v * 0.25, 9) - 0.5) + 0.3 * (_noise(u * 3.0, v * 3.0, 10)
                                                                         - 0.5)
    if tex == TEX_CAR:
        return 0.95 + 0.1 * _noise(u * 2.0, v * 2.0, 11)
    return 1.0


@njit(cache=True)
def texture_pattern(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,) float32 albedo multipliers of textures tex (N,) int at texture coords u, v (N,) in metres."""
    out = np.empty(len(tex), np.float32)
    for i in range(len(tex)):
        out[i] = _texture(tex[i], u[i], v[i])
    return out


@njit(cache=True)
def value_noise(u: np.ndarray, v: np.ndarray, salt: int) -> np.ndarray:
    """(N,) float64 smooth value noise in [0, 1] (unit cell) at coordinates u, v (N,)."""
    out = np.empty(len(u))
    for i in range(len(u)):
        out[i] = _noise(u[i], v[i], salt)
    return out


@njit(cache=True)
def transform_points(points: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(N,3) float64 rot @ p + trans for points (N,3), rot (3,3), trans (3,); zeros(3) to only rotate.

    A numba loop rather than `@`: OpenBLAS threads stall behind spinning worker threads of open3d."""
    out = np.empty((points.shape[0], 3))
    for i in range(points.shape[0]):
        for r in range(3):
            out[i, r] = (rot[r, 0] * points[i, 0] + rot[r, 1] * points[i, 1] + rot[r, 2] * points[i, 2]
                         + trans[r])
    return out


@njit(cache=True)
def dot_rows(vectors: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(N,) float64 dot products of rows of vectors (N,3) with direction (3,)."""
    out = np.empty(vectors.shape[0])
    for i in range(vectors.shape[0]):
        out[i] = vectors[i, 0] * direction[0] + vectors[i, 1] * direction[1] + vectors[i, 2] * direction[2]
    return out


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
        alb = albedo[g] * _texture(texture[g], u, v)
        alb_out[i] = min(max(alb, 0.0), 1.0)
        dot = normal[i, 0] * dirs[i, 0] + normal[i, 1] * dirs[i, 1] + normal[i, 2] * dirs[i, 2]
        sgn = -1.0 if dot > 0 else 1.0
        rng_out[i] = t
        for k in range(3):
            pt_out[i, k] = origins[i, k] + t * dirs[i, k]
            nrm_out[i, k] = sgn * normal[i, k]
        obj_out[i] = object_id[g]
        cls_out[i] = class_id[g]


# ---------------------------------------------------------------------------------------------- street layout
def _rects_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quads (4,2)."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-e[1], e[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


class _StreetBuilder:
    """Lays out the street along the ego path (stations every 2 m); objects placed in (s, lateral) coords."""

    DS = 2.0

    def __init__(self, rng: np.random.Generator, traj: Trajectory, n_moving: int) -> None:
        self.rng, self.traj, self.n_moving = rng, traj, n_moving
        self.b = MeshBuilder()
        self.next_obj = 5          # 0 ground, 1 road, 2 markings, 3 curbs, 4 sidewalks
        self.footprints: list[np.ndarray] = []
        t = traj.t0_ns + np.round(np.linspace(0, traj.duration_s, int(traj.duration_s * 50) + 1) * NS_PER_S)
        t = t.astype(np.int64)
        s = traj.distance_m(t)
        pose = traj.world_T_body(t)
        s, first = np.unique(s, return_index=True)
        self._s, self._xy = s, pose[first, :2, 3]
        self._psi = np.unwrap(np.arctan2(pose[first, 1, 0], pose[first, 0, 0]))
        self.length = float(s[-1])
        self.stations = np.arange(-40.0, self.length + 60.0 + 1e-9, self.DS)
        self.st_xy, self.st_psi = self.at(self.stations)
        self.s_cross = self._pick_crossing()

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre-line xy (N,2) and heading (N,) at arclength s (extended straight before/after the drive)."""
        s = np.atleast_1d(np.asarray(s, np.float64))
        sc = np.clip(s, 0.0, self.length)
        xy = np.stack([np.interp(sc, self._s, self._xy[:, 0]), np.interp(sc, self._s, self._xy[:, 1])],
                      axis=1)
        psi = np.interp(sc, self._s, self._psi)
        xy = xy + (s - sc)[:, None] * np.stack([np.cos(psi), np.sin(psi)], axis=1)
        return xy, psi

    def sl_to_xy(self, s: np.ndarray, lat: np.ndarray) -> np.ndarray:
        xy, psi = self.at(s)
        return xy + np.asarray(lat, np.float64).reshape(-1, 1) * np.stack([-np.sin(psi), np.cos(psi)], axis=1)

    def new_obj(self) -> int:
        self.next_obj += 1
        return self.next_obj - 1

    def _pick_crossing(self) -> float:
        d = self.traj.duration_s
        self.t_cross_ns = self.traj.t0_ns + int(self.rng.uniform(0.4, 0.6) * d * NS_PER_S)
        s_ego = float(self.traj.distance_m(self.t_cross_ns)[0])
        return min(s_ego + self.rng.uniform(20.0, 28.0), self.length + 40.0)

    def near_cross(self, s: float, margin: float) -> bool:
        return abs(s - self.s_cross) < CROSS_HALF_W + margin

    def lateral_of(self, pts: np.ndarray) -> np.ndarray:
        """Signed lateral offset of points (K,2) w.r.t. their nearest station (+left)."""
        d2 = ((pts[:, None, :] - self.st_xy[None]) ** 2).sum(-1)
        k = d2.argmin(axis=1)
        n = np.stack([-np.sin(self.st_psi[k]), np.cos(self.st_psi[k])], axis=1)
        return ((pts - self.st_xy[k]) * n).sum(-1)

    def clear_of_streets(self, poly: np.ndarray, lo: float, hi: float) -> bool:
        """True if a footprint (4,2) lies outside the corridor lo < lateral < hi and off the cross street."""
        edge = np.concatenate([poly[i] + np.linspace(0, 1, 6)[:, None] * (poly[(i + 1) % 4] - poly[i])
                               for i in range(4)])
        lat = self.lateral_of(edge)
        if np.any((lat > lo) & (lat < hi)):
            return False
        if _rects_overlap(poly, self.cross_poly):
            return False
        return not any(_rects_overlap(poly, f) for f in self.footprints)

    # ------------------------------------------------------------------ pieces
    def build(self) -> tuple[MeshArrays, list[MovingVehicle]]:
        self._cross_street_geometry()
        self._ground()
        self._road()
        self._buildings()
        self._street_furniture()
        self._parked_cars()
        static = self.b.build()
        return static, self._moving(static)

    def _ground(self) -> None:
        lo = np.minimum(self.st_xy.min(axis=0), self.cross_poly.min(axis=0)) - 150.0
        hi = np.maximum(self.st_xy.max(axis=0), self.cross_poly.max(axis=0)) + 150.0
        self.b.quad(np.r_[lo, GROUND_Z], np.r_[hi[0], lo[1], GROUND_Z], np.r_[hi, GROUND_Z],
                    np.r_[lo[0], hi[1], GROUND_Z], 0.35, TEX_GRASS, 0, CLASS_ID["ground"])

    def _cross_street_geometry(self) -> None:
        xy, psi = self.at(np.array([self.s_cross]))
        self.cross_c, self.cross_t = xy[0], np.array([np.cos(psi[0]), np.sin(psi[0])])
        self.cross_n = np.array([-self.cross_t[1], self.cross_t[0]])
        half_len = 60.0
        self.cross_poly = np.stack([
            self.cross_c + sgn_l * half_len * self.cross_n + sgn_t * CROSS_HALF_W * self.cross_t
            for sgn_l, sgn_t in ((-1, -1), (1, -1), (1, 1), (-1, 1))])

    def _road(self) -> None:
        b, st = self.b, self.stations
        road, mark, curb, walk = 1, 2, 3, 4
        for i in range(len(st) - 1):
            s0, s1 = st[i], st[i + 1]
            lats = np.array([ROAD_RIGHT - SIDEWALK_W, ROAD_RIGHT, ROAD_LEFT, ROAD_LEFT + SIDEWALK_W])
            p0 = self.sl_to_xy(np.full(4, s0), lats)
            p1 = self.sl_to_xy(np.full(4, s1), lats)
            z = 0.0
            b.quad(np.r_[p0[1], z], np.r_[p1[1], z], np.r_[p1[2], z], np.r_[p0[2], z], 0.22, TEX_ASPHALT,
                   road, CLASS_ID["road"], uv0=(s0, ROAD_RIGHT))
            if not (self.near_cross(s0, 0.0) or self.near_cross(s1, 0.0)):
                for side in (0, 1):
                    a, c = (0, 1) if side == 0 else (3, 2)
                    b.quad(np.r_[p0[c], 0.0], np.r_[p1[c], 0.0], np.r_[p1[c], CURB_H], np.r_[p0[c], CURB_H],
                           0.55, TEX_FLAT, curb, CLASS_ID["curb"], v_is_z=True)
                    b.quad(np.r_[p0[a], CURB_H], np.r_[p1[a], CURB_H], np.r_[p1[c], CURB_H],
                           np.r_[p0[c], CURB_H], 0.5, TEX_PAVING, walk, CLASS_ID["sidewalk"], uv0=(s0, 0.0))
                    b.quad(np.r_[p0[a], GROUND_Z], np.r_[p1[a], GROUND_Z], np.r_[p1[a], CURB_H],
                           np.r_[p0[a], CURB_H], 0.45, TEX_FLAT, curb, CLASS_ID["curb"], v_is_z=True)
            # Solid edge lines of the two driving lanes; dashed centre line (3 m dash every 9 m).
            for lat, w in ((-LANE_W / 2, 0.12), (LANE_W * 1.5, 0.12)):
                self._stripe(s0, s1, lat, w, mark)
            k = np.floor(s0 / 9.0)
            d0, d1 = max(s0, 9.0 * k), min(s1, 9.0 * k + 3.0)
            if d1 > d0:
                self._stripe(d0, d1, LANE_W / 2, 0.15, mark)
        self._cross_road(road)

    def _stripe(self, s0: float, s1: float, lat: float, w: float, obj: int) -> None:
        lats = np.array([lat - w / 2, lat - w / 2, lat + w / 2, lat + w / 2])
        p = self.sl_to_xy(np.array([s0, s1, s1, s0]), lats)
        z = 0.004
        self.b.quad(np.r_[p[0], z], np.r_[p[1], z], np.r_[p[2], z], np.r_[p[3], z], 0.85, TEX_FLAT, obj,
                    CLASS_ID["lane_marking"])

    def _cross_road(self, road: int) -> None:
        c, n, t = self.cross_c, self.cross_n, self.cross_t
        for lo, hi in ((-60.0, ROAD_RIGHT), (ROAD_LEFT, 60.0)):
            edges = np.arange(lo, hi, 4.0).tolist() + [hi]
            for a, e in zip(edges[:-1], edges[1:]):
                q0, q1 = np.r_[c + a * n - CROSS_HALF_W * t, 0.0], np.r_[c + e * n - CROSS_HALF_W * t, 0.0]
                q2, q3 = np.r_[c + e * n + CROSS_HALF_W * t, 0.0], np.r_[c + a * n + CROSS_HALF_W * t, 0.0]
                self.b.quad(q0, q1, q2, q3, 0.22, TEX_ASPHALT, road, CLASS_ID["road"], uv0=(a, 0.0))

    def _buildings(self) -> None:
        rng = self.rng
        for side in (-1, 1):
            front = ROAD_RIGHT - SIDEWALK_W if side < 0 else ROAD_LEFT + SIDEWALK_W
            s = -35.0 + rng.uniform(0, 6)
            while s < self.length + 55.0:
                width = rng.uniform(8.0, 20.0)
                depth = rng.uniform(8.0, 14.0)
                setback = rng.uniform(0.5, 3.0)
                height = rng.uniform(6.0, 22.0)
                mid = s + width / 2
                lat = front + side * (setback + depth / 2)
                c = self.sl_to_xy(np.array([mid]), np.array([lat]))[0]
                psi = float(self.at(np.array([mid]))[1][0])
                poly = _footprint(c, width, depth, psi)
                lo, hi = ROAD_RIGHT - SIDEWALK_W - 0.3, ROAD_LEFT + SIDEWALK_W + 0.3
                if self.clear_of_streets(poly, lo, hi):
                    self.footprints.append(poly)
                    tex = TEX_FACADE if rng.random() < 0.7 else TEX_PANELS
                    self.b.box(c, GROUND_Z, height, width, depth, psi, rng.uniform(0.35, 0.8), tex,
                               self.new_obj(), CLASS_ID["building"], top_tex=TEX_FLAT, top_albedo=0.3)
                s += width + (rng.uniform(1.0, 4.0) if rng.random() < 0.7 else rng.uniform(6.0, 12.0))

    def _street_furniture(self) -> None:
        rng, b = self.rng, self.b
        for side in (-1, 1):
            curb_lat = ROAD_RIGHT if side < 0 else ROAD_LEFT
            s = -30.0 + rng.uniform(0, 10)
            while s < self.length + 50.0:
                if not self.near_cross(s, 2.0):
                    self._pole(s, curb_lat + side * 0.6, side)
                s_tree = s + rng.uniform(6.0, 12.0)
                if not self.near_cross(s_tree, 3.0) and rng.random() < 0.75:
                    self._tree(s_tree, curb_lat + side * rng.uniform(1.4, 2.2))
                s += rng.uniform(16.0, 26.0)
            s = -30.0 + rng.uniform(0, 15)
            while s < self.length + 50.0:
                length = rng.uniform(3.0, 8.0)
                lat = curb_lat + side * (SIDEWALK_W + rng.uniform(0.6, 1.2))
                c = self.sl_to_xy(np.array([s + length / 2]), np.array([lat]))[0]
                psi = float(self.at(np.array([s + length / 2]))[1][0])
                poly = _footprint(c, length, 1.0, psi)
                if not self.near_cross(s + length / 2, length / 2 + 2.0) and self.clear_of_streets(
                        poly, ROAD_RIGHT - SIDEWALK_W, ROAD_LEFT + SIDEWALK_W):
                    b.box(c, GROUND_Z, rng.uniform(0.9, 1.6), length, 1.0, psi, rng.uniform(0.25, 0.45),
                          TEX_FOLIAGE, self.new_obj(), CLASS_ID["vegetation"])
                s += length + rng.uniform(4.0, 15.0)

    def _pole(self, s: float, lat: float, side: int) -> None:
        rng, b = self.rng, self.b
        c = self.sl_to_xy(np.array([s]), np.array([lat]))[0]
        psi = float(self.at(np.array([s]))[1][0])
        height = rng.uniform(6.0, 8.0)
        obj = self.new_obj()
        b.prism(c, CURB_H, height, 0.11, 6, 0.5, TEX_FLAT, obj, CLASS_ID["pole"])
        inward = -side * np.array([-np.sin(psi), np.cos(psi)])
        if rng.random() < 0.7:   # lamp arm reaching over the road
            arm_c = c + inward * 1.2
            b.box(arm_c, height - 0.25, height - 0.1, 2.4, 0.15, float(np.arctan2(inward[1], inward[0])), 0.5,
                  TEX_FLAT, obj, CLASS_ID["pole"])
        if rng.random() < 0.5:   # sign plate facing traffic
            sc = c + inward * 0.06
            b.box(sc, 2.2, 2.9, 0.04, 0.7, psi, 0.9, TEX_FLAT, obj, CLASS_ID["pole"])

    def _tree(self, s: float, lat: float) -> None:
        rng, b = self.rng, self.b
        c = self.sl_to_xy(np.array([s]), np.array([lat]))[0]
        obj = self.new_obj()
        trunk_h = rng.uniform(2.0, 3.0)
        b.prism(c, CURB_H, trunk_h + 0.6, 0.16, 5, 0.3, TEX_FLAT, obj, CLASS_ID["vegetation"])
        r = rng.uniform(1.3, 2.2)
        b.blob(np.r_[c, trunk_h + 0.6 * r], np.array([r, r, 0.8 * r]), rng.uniform(0.25, 0.45), TEX_FOLIAGE,
               obj, CLASS_ID["vegetation"], rng)

    def _parked_cars(self) -> None:
        rng = self.rng
        for lat in (-LANE_W / 2 - 1.25, LANE_W * 1.5 + 1.25):
            s = -35.0 + rng.uniform(0, 5)
            while s < self.length + 55.0:
                length = rng.uniform(4.0, 4.8)
                mid = s + length / 2
                if rng.random() < 0.55 and not self.near_cross(mid, length / 2 + 1.5):
                    c = self.sl_to_xy(np.array([mid]), np.array([lat + rng.uniform(-0.15, 0.15)]))[0]
                    psi = float(self.at(np.array([mid]))[1][0]) + rng.uniform(-0.04, 0.04)
                    car_mesh(length, rng.uniform(1.7, 1.9), rng.uniform(0.1, 0.85), self.new_obj(),
                             CLASS_ID["parked_car"], c, psi, self.b)
                s += length + rng.uniform(1.0, 4.0)

    def _moving(self, static: MeshArrays) -> list[MovingVehicle]:
        rng = self.rng
        first = int(static.object_id.max()) + 1
        side = rng.choice([-1.0, 1.0])
        # Crossing car: drives along the cross street (2 m off its centre line), over the ego lane at t_cross.
        lane = -side * 2.0 * self.cross_t
        path = np.stack([self.cross_c + side * 60.0 * self.cross_n + lane,
                         self.cross_c - side * 60.0 * self.cross_n + lane])
        body = car_mesh(4.5, 1.85, float(rng.uniform(0.6, 0.9)), first, CLASS_ID["moving_vehicle"]).build()
        speed = float(rng.uniform(7.0, 10.0))
        vehicles = [MovingVehicle(first, body, path, speed, self.t_cross_ns, 60.0)]
        if self.n_moving == 2:
            # Oncoming car in the opposite lane, passing the ego at t_pass (>= 3 s apart from the crossing).
            st = self.stations[::-1]
            path = self.sl_to_xy(st, np.full(len(st), LANE_W))
            sp = float(rng.uniform(7.0, 10.0))
            d = self.traj.duration_s
            for _ in range(20):
                t_pass = self.traj.t0_ns + int(rng.uniform(0.2, 0.85) * d * NS_PER_S)
                s_ego = float(self.traj.distance_m(t_pass)[0])
                t_at_cross = t_pass + (s_ego - self.s_cross) / sp * NS_PER_S
                if abs(t_at_cross - self.t_cross_ns) > 3 * NS_PER_S:
                    break
            s_ref = float(st[0] - s_ego)
            body2 = car_mesh(4.3, 1.8, float(rng.uniform(0.1, 0.4)), first + 1,
                             CLASS_ID["moving_vehicle"]).build()
            vehicles.append(MovingVehicle(first + 1, body2, path, sp, t_pass, s_ref))
        return vehicles
