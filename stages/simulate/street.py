"""The procedural, seeded street generator: one static mesh along the ego trajectory plus moving vehicles.

The street follows the ego path: road with lane markings, curbs and sidewalks, a cross street, building facades
with windows, poles with lamp arms and signs, trees and hedges, parked cars and a ground plane; a car crosses
the ego's path on the cross street and (optionally) another comes the other way. Objects are placed in
(arclength s, lateral offset) coordinates of the path; `build_street` returns the mesh and the vehicles.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from schemas.units import NS_PER_S
from stages.simulate.mesh import CLASS_ID, MeshArrays, MeshBuilder, car_mesh, footprint
from stages.simulate.textures import TEX_ASPHALT, TEX_FACADE, TEX_FLAT, TEX_FOLIAGE, TEX_GRASS, TEX_PANELS, TEX_PAVING
from stages.simulate.vehicles import MovingVehicle

if TYPE_CHECKING:
    from stages.simulate.trajectory import Trajectory

# Street cross-section: lateral offsets (m) from the ego path (centre of the ego's right-hand lane), +left.
LANE_W = 3.5
ROAD_RIGHT = -LANE_W / 2 - 2.5          # right parking lane outer edge
ROAD_LEFT = LANE_W * 1.5 + 2.5          # left parking lane outer edge
SIDEWALK_W = 3.5
CURB_H = 0.15
GROUND_Z = -0.02
CROSS_HALF_W = 4.5                      # cross street half width (m)


def build_street(rng: np.random.Generator, trajectory: Trajectory, n_moving: int
                 ) -> tuple[MeshArrays, list[MovingVehicle]]:
    """The static street mesh along `trajectory` and its `n_moving` (1 or 2) moving vehicles, drawn from `rng`."""
    return StreetBuilder(rng, trajectory, n_moving).build()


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


class StreetBuilder:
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
                poly = footprint(c, width, depth, psi)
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
                poly = footprint(c, length, 1.0, psi)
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
