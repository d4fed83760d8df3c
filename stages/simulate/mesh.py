"""Triangle meshes of the simulated world: `MeshArrays` (geometry + per-triangle material and labels), the
`MeshBuilder` that accumulates planar quads, boxes, prisms and blobs into one mesh, and the box-ish `car_mesh`.

Each triangle carries a base albedo, a procedural texture id (`stages.simulate.textures`), per-corner texture
coordinates in metres, an object id and a class id (`CLASS_NAMES`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.simulate.textures import TEX_CAR, TEX_FLAT

CLASS_NAMES = ("ground", "road", "lane_marking", "curb", "sidewalk", "building", "pole", "vegetation",
               "parked_car", "moving_vehicle")
CLASS_ID = {name: i for i, name in enumerate(CLASS_NAMES)}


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
        corners = footprint(center_xy, length, width, yaw)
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
        bottom = footprint(center_xy, length, width, yaw)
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


def footprint(center_xy: np.ndarray, length: float, width: float, yaw: float) -> np.ndarray:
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
