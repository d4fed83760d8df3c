"""Deskewed scans in the world frame with their dynamic-point labels, held in a rolling window.

A `WorldScan` is one odometry scan moved into the world frame (`world_T_body` at the scan's reference time
applied to its deskewed body-frame points), with what free-space carving (`free_space`) needs to use it as a
neighbour: the LiDAR origin and world -> LiDAR rotation of each column at the column's own main time, and the
min-filtered measured range of each pixel. `ScanWindow` reads the deskewed scans forward, one odometry chunk at a
time, and forgets scans the caller releases: memory is bounded by the window, not the sequence. Points are
labelled lazily: only the points that land in some camera image at some sample are ever tested (each once, by
every `stride`-th neighbour scan within `window`), which is most of the work of the stage saved on the points
behind and beside the cameras.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from stages.ground_truth.free_space import BeamGrid, free_votes, min_filtered_range
from stages.odometry.api import DeskewedScan, Trajectory

# range of a pixel whose column has no main time: never "seen through" (0 < any point's range)
UNKNOWN_RANGE = 0.0


@dataclass
class WorldScan:
    """One scan in the world frame.

    pos: position in the odometry scan sequence; scan: decode scan number; t_ns: reference time (main ns);
    world_T_body (4,4) float64 at t_ns; points_world_m (N,3) float32; pixel (N,) int64 linear staggered index
    h*W+w of each point; origin_world_m (W,3) and lidar_R_world (W,3,3) float64 per column;
    range_min_m (H,W) float32 (inf: no return, 0: column without time); labelled (N,) bool: tested for motion;
    dynamic (N,) bool: labelled and found moving.
    """

    pos: int
    scan: int
    t_ns: int
    world_T_body: np.ndarray
    points_world_m: np.ndarray
    pixel: np.ndarray
    origin_world_m: np.ndarray
    lidar_R_world: np.ndarray
    range_min_m: np.ndarray
    labelled: np.ndarray
    dynamic: np.ndarray


def world_scan(pos: int, deskewed: DeskewedScan, column_t_ns: np.ndarray, column_mapped: np.ndarray,
               traj: Trajectory, body_T_lidar: np.ndarray, grid: BeamGrid) -> WorldScan:
    """`deskewed` (body frame at its t_ns) in the world frame, with per-column LiDAR poses at `column_t_ns`
    (clamped into the trajectory span: the first scan's early columns lie before its first knot) and each
    point's range from its beam origin (`grid.offset_m`) in its column's LiDAR frame, as free_votes measures it."""
    h, w = deskewed.valid.shape
    world_T_body = traj.poses_at(np.array([deskewed.t_ns]))[0]
    pixel = np.flatnonzero(deskewed.valid.ravel()).astype(np.int64)
    p_body = deskewed.xyz_body_m.reshape(-1, 3)[pixel].astype(np.float64)
    points = (p_body @ world_T_body[:3, :3].T + world_T_body[:3, 3]).astype(np.float32)
    lo, hi = traj.span_ns
    t_col = np.clip(np.where(column_mapped, column_t_ns, deskewed.t_ns), lo, hi)
    world_T_lidar = traj.poses_at(t_col) @ body_T_lidar
    origin = np.ascontiguousarray(world_T_lidar[:, :3, 3])
    lidar_R_world = np.ascontiguousarray(np.transpose(world_T_lidar[:, :3, :3], (0, 2, 1)))
    col = pixel % w
    p_lidar = np.einsum("nij,nj->ni", lidar_R_world[col], points.astype(np.float64) - origin[col])
    rng = np.full(h * w, np.inf, np.float64)
    rng[pixel] = np.linalg.norm(p_lidar - grid.offset_m.reshape(-1, 3)[pixel], axis=1)
    rng = rng.reshape(h, w)
    rng[:, ~column_mapped] = UNKNOWN_RANGE
    n = pixel.size
    return WorldScan(pos, deskewed.scan, deskewed.t_ns, world_T_body, points, pixel, origin, lidar_R_world,
                     min_filtered_range(rng, grid.pixel_shift_by_row).astype(np.float32), np.zeros(n, bool),
                     np.zeros(n, bool))


@dataclass(frozen=True)
class DynamicRule:
    """Free-space carving settings: the neighbours every `stride`-th scan within `window` each side vote;
    min_votes; margins (m, share of range). window 0 = no labelling."""

    window: int
    stride: int
    min_votes: int
    margin_m: float
    margin_rel: float

    def voters(self, pos: int, n_scans: int) -> list[int]:
        """Positions of the scans that vote on scan `pos`'s points."""
        offsets = range(self.stride, self.window + 1, self.stride)
        return [k for d in offsets for k in (pos - d, pos + d) if 0 <= k < n_scans]


@dataclass
class ScanWindow:
    """Forward-only window over the sequence's `WorldScan`s (see the module docstring).

    scans: the deskewed scans in sequence order (an iterator: read lazily); make(pos, deskewed) builds a
    WorldScan; n_scans: their number; grid: the sensor's beams; rule: dynamic labelling.
    """

    scans: Iterator[DeskewedScan]
    make: Callable[[int, DeskewedScan], WorldScan]
    n_scans: int
    grid: BeamGrid
    rule: DynamicRule
    held: dict[int, WorldScan] = field(default_factory=dict)
    _next_pos: int = 0

    def _load_until(self, pos: int) -> None:
        while self._next_pos <= min(pos, self.n_scans - 1):
            self.held[self._next_pos] = self.make(self._next_pos, next(self.scans))
            self._next_pos += 1

    def get(self, pos: int) -> WorldScan:
        """Scan `pos` (loading the scans up to it); KeyError if it was released."""
        self._load_until(pos)
        return self.held[pos]

    def label(self, scan: WorldScan, index: np.ndarray) -> None:
        """Test the points `index` (into scan's points) not tested yet against the scan's voters."""
        todo = index[~scan.labelled[index]]
        if todo.size == 0 or self.rule.window == 0:
            scan.labelled[todo] = True
            return
        voters = self.rule.voters(scan.pos, self.n_scans)
        self._load_until(max(voters, default=scan.pos))
        points = np.ascontiguousarray(scan.points_world_m[todo])
        votes = np.zeros(todo.size, np.int32)
        g = self.grid
        for k in voters:
            v = self.held.get(k)
            if v is not None:
                free_votes(points, v.origin_world_m, v.lidar_R_world, v.range_min_m, g.row_elevation_rad, g.az0_rad,
                           g.daz_rad, g.offset_m, self.rule.margin_m, self.rule.margin_rel, votes)
        scan.dynamic[todo] = votes >= self.rule.min_votes
        scan.labelled[todo] = True

    def release_before(self, pos: int) -> list[WorldScan]:
        """Forget the scans before `pos` that no later label needs (those beyond the voting reach); returns them."""
        gone = [k for k in self.held if k < pos - self.rule.window]
        return [self.held.pop(k) for k in sorted(gone)]
