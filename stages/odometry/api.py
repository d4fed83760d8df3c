"""Read API of the odometry output: the one module other stages (ground_truth, windows, report) import.

    traj = trajectory("data/mini/odometry")
    world_T_body = traj.poses_at(t_ns)              # (M,4,4) float64, SE(3)-interpolated, main-clock int64 ns
    v_mps, w_radps = traj.velocities_at(t_ns)       # (M,3) body-frame linear / angular velocity
    for scan in iter_deskewed_scans("data/mini/odometry"):
        scan.xyz_body_m, scan.valid                 # (H,W,3) float32 body frame at scan.t_ns, (H,W) bool

`ScanGeometry.from_sensor_info(info)` is the sensor's XYZ lookup table (beam directions, staggered) the points
were made with.

Frames: body x forward, y left, z up (the rig's); world = body at the first scan; `a_T_b` maps b points to a.
Times outside the trajectory's span are an `OctoError` (ask inside `trajectory_span`).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.shards import ShardSet, open_shards
from stages.odometry.layout import (
    POSES_STREAM,
    REPORT_FILE,
    SCAN_INDEX_STREAM,
    SCANS_STREAM,
    STAGE_NAME,
    poses_from_table,
)
from stages.odometry.points import ScanGeometry
from stages.odometry.trajectory import Trajectory

__all__ = ["DeskewedScan", "DeskewedScans", "ScanGeometry", "Trajectory", "iter_deskewed_scans", "odometry_report",
           "open_odometry", "poses_table", "read_deskewed_scan", "scan_index", "trajectory", "trajectory_span"]

Odometry = str | Path | ShardSet


def open_odometry(odometry: Odometry) -> ShardSet:
    """The odometry output at `odometry` (ShardError when incomplete or written by another stage)."""
    return odometry if isinstance(odometry, ShardSet) else open_shards(odometry, stage=STAGE_NAME)


def poses_table(odometry: Odometry) -> pa.Table:
    """The poses table (`layout.POSES`): scan, t_ns, world_T_body_RC (16 columns), body velocities."""
    return open_odometry(odometry).read_table(POSES_STREAM)


def trajectory(odometry: Odometry) -> Trajectory:
    """The trajectory: `poses_at(t_ns)`, `velocities_at(t_ns)` at any main-clock times inside its span."""
    t, P, lin, ang = poses_from_table(poses_table(odometry))
    return Trajectory(t, P, lin, ang)


def trajectory_span(odometry: Odometry) -> tuple[int, int]:
    """[first, last] scan reference time (int64 main ns) between which poses can be asked."""
    return trajectory(odometry).span_ns


def scan_index(odometry: Odometry) -> pa.Table:
    """One row per deskewed scan (`layout.SCAN_INDEX`: scan, t_ns, chunk, row, n_valid)."""
    return open_odometry(odometry).read_table(SCAN_INDEX_STREAM)


@dataclass(frozen=True)
class DeskewedScan:
    """A deskewed scan: xyz_body_m (H,W,3) float32 (body frame at t_ns, staggered), valid (H,W) bool."""

    scan: int
    t_ns: int
    xyz_body_m: np.ndarray
    valid: np.ndarray
    pixel_shift_by_row: np.ndarray


def _chunk(shards: ShardSet, name: str) -> dict[str, np.ndarray]:
    return shards.npz(SCANS_STREAM, name)


class DeskewedScans:
    """Deskewed scans by decode scan number, for random access: keeps the last chunk read, so scans asked
    in time order cost one chunk load per chunk (up to 50 scans), not one per scan.

        scans = DeskewedScans("data/mini/odometry")
        scan = scans[587]                           # KeyError if scan 587 has no deskewed scan
    """

    def __init__(self, odometry: Odometry) -> None:
        self.shards = open_odometry(odometry)
        idx = scan_index(self.shards).to_pydict()
        self._where = {int(s): (c, int(r)) for s, c, r in zip(idx["scan"], idx["chunk"], idx["row"], strict=True)}
        self._name: str | None = None
        self._chunk: dict[str, np.ndarray] = {}

    def __contains__(self, scan: int) -> bool:
        return int(scan) in self._where

    def __getitem__(self, scan: int) -> DeskewedScan:
        where = self._where.get(int(scan))
        if where is None:
            raise KeyError(f"{self.shards.directory}: scan {scan} has no deskewed scan (see scan_index)")
        name, r = where
        if name != self._name:
            self._chunk, self._name = _chunk(self.shards, name), name
        d = self._chunk
        return DeskewedScan(int(scan), int(d["t_ns"][r]), d["xyz_body_m"][r], d["valid"][r], d["pixel_shift_by_row"])


def read_deskewed_scan(odometry: Odometry, scan: int) -> DeskewedScan:
    """The deskewed scan of decode scan number `scan` (KeyError if absent); for many scans use `DeskewedScans`."""
    return DeskewedScans(odometry)[scan]


def iter_deskewed_scans(odometry: Odometry) -> Iterator[DeskewedScan]:
    """Every deskewed scan in time order, one chunk in memory at a time."""
    shards = open_odometry(odometry)
    for name in shards.streams[SCANS_STREAM]["files"]:
        d = _chunk(shards, name.removesuffix(".npz"))
        for r in range(d["scan"].size):
            yield DeskewedScan(int(d["scan"][r]), int(d["t_ns"][r]), d["xyz_body_m"][r], d["valid"][r],
                               d["pixel_shift_by_row"])


def odometry_report(odometry: Odometry) -> dict[str, Any]:
    """`odometry_report.json`: per backend step metrics against truth, timings, skipped scans."""
    shards = open_odometry(odometry)
    return dict(json.loads((shards.directory / REPORT_FILE).read_text()))
