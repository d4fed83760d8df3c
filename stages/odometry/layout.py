"""Names and schemas of the odometry output directory (shared by the stage and its read API).

- `poses/` (POSES): one row per scan: `scan` (decode scan number), `t_ns` (int64 main ns, the scan's deskew
  reference time = its latest point), `world_T_body_RC` for R, C in 0..3 (the 4x4 pose, row-major; maps body
  points to world; body x forward, y left, z up; world = body at the first scan), body-frame linear velocity
  `velocity_body_mps_{x,y,z}` (m/s) and angular velocity `angular_velocity_body_radps_{x,y,z}` (rad/s);
- `scans/chunk_NNNNN.npz`: `xyz_body_m` (K,H,W,3) float32 deskewed points in the body frame at `t_ns`, staggered
  like the decoded range images; `valid` (K,H,W) bool; `scan` (K,) int64; `t_ns` (K,) int64;
  `pixel_shift_by_row` (H,) int64 (to destagger: row u rolled by shift[u]);
- `scan_index/` (SCAN_INDEX): scan, t_ns, chunk (file stem), row (in the chunk), n_valid;
- `steps/<step>/` (POSES, only with `keep_steps`): the poses after each step (first_pass, refine_1, ...);
- `odometry_report.json`: per step metrics against truth, timings, skipped scans; `qa/odometry.png`.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

STAGE_NAME = "odometry"
POSES_STREAM = "poses"
SCANS_STREAM = "scans"
STEPS_STREAM = "steps"  # with keep_steps: steps/<step>/ POSES tables of every step
INPUT_STREAM = "input"  # counters only: pixels dropped by reason, scans skipped by reason
SCAN_INDEX_STREAM = "scan_index"
QA_STREAM = "qa"
REPORT_FILE = "odometry_report.json"
FIGURE_FILE = "odometry.png"

POSE_COLUMNS = [f"world_T_body_{r}{c}" for r in range(4) for c in range(4)]
VEL_COLUMNS = ["velocity_body_mps_x", "velocity_body_mps_y", "velocity_body_mps_z"]
ANG_COLUMNS = ["angular_velocity_body_radps_x", "angular_velocity_body_radps_y", "angular_velocity_body_radps_z"]
POSES = pa.schema([("scan", pa.int64()), ("t_ns", pa.int64())]
                  + [(c, pa.float64()) for c in POSE_COLUMNS + VEL_COLUMNS + ANG_COLUMNS])
SCAN_INDEX = pa.schema([("scan", pa.int64()), ("t_ns", pa.int64()), ("chunk", pa.string()), ("row", pa.int32()),
                        ("n_valid", pa.int64())])


def chunk_name(chunk: int) -> str:
    """File stem of deskewed-scan chunk number `chunk`."""
    return f"chunk_{chunk:05d}"


def poses_columns(scan: np.ndarray, t_ns: np.ndarray, world_T_body: np.ndarray, lin: np.ndarray,
                  ang: np.ndarray) -> dict[str, np.ndarray]:
    """The POSES columns of (N,) scans, times, (N,4,4) poses, (N,3) velocities."""
    cols: dict[str, np.ndarray] = {"scan": np.asarray(scan, np.int64), "t_ns": np.asarray(t_ns, np.int64)}
    flat = world_T_body.reshape(-1, 16)
    cols.update({c: flat[:, i] for i, c in enumerate(POSE_COLUMNS)})
    cols.update({c: lin[:, i] for i, c in enumerate(VEL_COLUMNS)})
    cols.update({c: ang[:, i] for i, c in enumerate(ANG_COLUMNS)})
    return cols


def poses_from_table(table: pa.Table) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t_ns (N,), world_T_body (N,4,4), linear (N,3), angular (N,3)) from a POSES table."""
    t = table.column("t_ns").to_numpy().astype(np.int64)
    P = np.column_stack([table.column(c).to_numpy() for c in POSE_COLUMNS]).reshape(-1, 4, 4)
    lin = np.column_stack([table.column(c).to_numpy() for c in VEL_COLUMNS])
    ang = np.column_stack([table.column(c).to_numpy() for c in ANG_COLUMNS])
    return t, P, lin, ang
