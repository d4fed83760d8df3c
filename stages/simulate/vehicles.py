"""Moving vehicles of the simulated world: a car mesh driving along a polyline at constant speed."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas.units import NS_PER_S
from stages.simulate.mesh import MeshArrays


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
