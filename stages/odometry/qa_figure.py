"""QA figure of an odometry run against truth: top view (estimate after SE(3) alignment vs truth) and the
position / rotation / velocity errors over main time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from schemas.units import NS_PER_S
from stages.odometry.evaluate import aligned_positions
from stages.odometry.se3 import so3_log
from stages.odometry.trajectory import Trajectory


def write_figure(path: Path, est: Trajectory, truth: Trajectory, label: str) -> None:
    """PNG at `path`: left, top view (x east, y north, m); right, aligned position error (cm), relative rotation
    error between consecutive scans (deg) and body speed error (m/s) over main time (s)."""
    t, p_est, p_ref = aligned_positions(est, truth)
    ts = t.astype(np.float64) / NS_PER_S
    keep = np.isin(est.t_ns, t)
    P, Q = est.world_T_body[keep], truth.poses_at(t)
    rel_e = np.swapaxes(P[:-1, :3, :3], 1, 2) @ P[1:, :3, :3]
    rel_q = np.swapaxes(Q[:-1, :3, :3], 1, 2) @ Q[1:, :3, :3]
    rot_err = np.degrees(np.linalg.norm(so3_log(np.swapaxes(rel_q, 1, 2) @ rel_e), axis=1))
    lin, _ = est.knot_velocities()
    tlin, _ = truth.velocities_at(t)
    fig = Figure(figsize=(13, 6), dpi=100)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 2)
    top = fig.add_subplot(grid[:, 0])
    top.plot(p_ref[:, 0], p_ref[:, 1], "k-", lw=2, label="truth")
    top.plot(p_est[:, 0], p_est[:, 1], "r--", lw=1, label=f"{label} (SE(3)-aligned)")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.legend()
    top.set_title("top view")
    axes = [fig.add_subplot(grid[i, 1]) for i in range(3)]
    axes[0].plot(ts, 100 * np.linalg.norm(p_est - p_ref, axis=1), ".-", ms=3)
    axes[0].set_ylabel("position error (cm)")
    axes[1].plot(ts[1:], rot_err, ".-", ms=3)
    axes[1].set_ylabel("scan-to-scan\nrotation error (deg)")
    axes[2].plot(ts, np.linalg.norm(lin[keep] - tlin, axis=1), ".-", ms=3)
    axes[2].set_ylabel("velocity error (m/s)")
    axes[2].set_xlabel("main time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
