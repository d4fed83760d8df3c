"""Deskewed scans in the world frame with their dynamic-point labels, held in a rolling window.

A `WorldScan` is one odometry scan moved into the world frame (`world_T_body` at the scan's reference time
applied to its deskewed body-frame points), with what free-space carving (`free_space`) needs to use it as a
neighbour: the LiDAR origin and world -> LiDAR rotation of each column at the column's own main time, and the
min-filtered measured range of each pixel. `ScanWindow` reads the deskewed scans forward, one odometry chunk at a
time, labels each scan's points once all its neighbours within `dynamic_window` are loaded, and forgets scans the
caller releases: memory is bounded by the window, not the sequence.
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
    range_min_m (H,W) float32 (inf: no return, 0: column without time); votes (N,) int32 free-space votes;
    dynamic (N,) bool, set once labelled.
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
    votes: np.ndarray
    dynamic: np.ndarray | None = None
    static_points: np.ndarray | None = None
    dynamic_points: np.ndarray | None = None

    def label(self, dynamic: np.ndarray) -> None:
        """Set the (N,) bool dynamic labels and split the points into `static_points` / `dynamic_points` ((M,3)
        float32 world)."""
        self.dynamic = dynamic
        self.static_points = np.ascontiguousarray(self.points_world_m[~dynamic])
        self.dynamic_points = np.ascontiguousarray(self.points_world_m[dynamic])


def world_scan(pos: int, deskewed: DeskewedScan, column_t_ns: np.ndarray, column_mapped: np.ndarray,
               traj: Trajectory, body_T_lidar: np.ndarray, shift: np.ndarray) -> WorldScan:
    """`deskewed` (body frame at its t_ns) in the world frame, with per-column LiDAR poses at `column_t_ns`
    (clamped into the trajectory span: the first scan's early columns lie before its first knot)."""
    h, w = deskewed.valid.shape
    world_T_body = traj.poses_at(np.array([deskewed.t_ns]))[0]
    flat = deskewed.valid.ravel()
    pixel = np.flatnonzero(flat).astype(np.int64)
    p_body = deskewed.xyz_body_m.reshape(-1, 3)[pixel].astype(np.float64)
    points = (p_body @ world_T_body[:3, :3].T + world_T_body[:3, 3]).astype(np.float32)
    lo, hi = traj.span_ns
    t_col = np.clip(np.where(column_mapped, column_t_ns, deskewed.t_ns), lo, hi)
    world_T_lidar = traj.poses_at(t_col) @ body_T_lidar
    origin = np.ascontiguousarray(world_T_lidar[:, :3, 3])
    lidar_R_world = np.ascontiguousarray(np.transpose(world_T_lidar[:, :3, :3], (0, 2, 1)))
    rng = np.full(h * w, np.inf, np.float64)
    rng[pixel] = np.linalg.norm(points.astype(np.float64) - origin[pixel % w], axis=1)
    rng = rng.reshape(h, w)
    rng[:, ~column_mapped] = UNKNOWN_RANGE
    return WorldScan(pos, deskewed.scan, deskewed.t_ns, world_T_body, points, pixel, origin, lidar_R_world,
                     min_filtered_range(rng, shift).astype(np.float32), np.zeros(pixel.size, np.int32))


@dataclass(frozen=True)
class DynamicRule:
    """Free-space carving settings: window (scans each side that vote), min_votes, margins (m, share of range)."""

    window: int
    min_votes: int
    margin_m: float
    margin_rel: float


@dataclass
class ScanWindow:
    """Forward-only window over the sequence's `WorldScan`s (see the module docstring).

    scans: the deskewed scans in sequence order (an iterator: read lazily); make(pos, deskewed) builds a
    WorldScan; n_scans: their number; grid: the sensor's beams; rule: dynamic labelling (None: no labelling).
    """

    scans: Iterator[DeskewedScan]
    make: Callable[[int, DeskewedScan], WorldScan]
    n_scans: int
    grid: BeamGrid
    rule: DynamicRule | None
    held: dict[int, WorldScan] = field(default_factory=dict)
    _next_pos: int = 0
    _voted: set[tuple[int, int]] = field(default_factory=set)

    def _load_until(self, pos: int) -> None:
        while self._next_pos <= min(pos, self.n_scans - 1):
            self.held[self._next_pos] = self.make(self._next_pos, next(self.scans))
            self._next_pos += 1

    def _vote(self, target: WorldScan, voter: WorldScan) -> None:
        assert self.rule is not None
        if (target.pos, voter.pos) in self._voted:
            return
        free_votes(target.points_world_m, voter.origin_world_m, voter.lidar_R_world, voter.range_min_m,
                   self.grid.row_elevation_rad, self.grid.az0_rad, self.grid.daz_rad, self.rule.margin_m,
                   self.rule.margin_rel, target.votes)
        self._voted.add((target.pos, voter.pos))

    def get(self, pos: int) -> WorldScan:
        """Scan `pos`, labelled (its voters loaded and applied); KeyError if it was released."""
        reach = self.rule.window if self.rule is not None else 0
        self._load_until(pos + reach)
        scan = self.held[pos]
        if scan.dynamic is None and self.rule is not None:
            for k in range(pos - reach, pos + reach + 1):
                if k != pos and k in self.held:
                    self._vote(scan, self.held[k])
            scan.label(scan.votes >= self.rule.min_votes)
            self._voted = {pair for pair in self._voted if pair[0] != pos}
        elif scan.dynamic is None:
            scan.label(np.zeros(scan.votes.size, dtype=bool))
        return scan

    def release_before(self, pos: int) -> None:
        """Forget scans before `pos` that no later label needs."""
        reach = self.rule.window if self.rule is not None else 0
        for k in [k for k in self.held if k < pos - reach]:
            del self.held[k]
