"""Accuracy of an estimated trajectory against the simulator's truth, with evo's metric definitions.

- APE: after SE(3) Umeyama alignment of the estimate to truth (`evo` `align`, no scale), the RMSE of the
  translation error (m) and of the rotation angle (deg) of `E_i = Q_i^-1 P_i`.
- RPE: relative error `E_ij = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)` over all pairs (evo `all_pairs`), RMS of the
  translation norm (m) and rotation angle (deg); over 0.2 s (pairs `k` scans apart, k = round(0.2 s / median
  scan period), evo unit `frames`) and over 10 m of travel (evo unit `meters`). drift_pct: the 10 m translation
  RPE RMS as a percentage of 10 m.
- velocity: RMSE (m/s) of the body linear velocity vector and (rad/s) of the body angular velocity, against
  truth interpolated at the scan times.

Poses are world_T_body at main-clock times; truth's world differs from the estimate's (alignment fixes it).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from schemas.units import NS_PER_S
from stages.odometry.trajectory import Trajectory

RPE_SHORT_S = 0.2
RPE_LONG_M = 10.0
TRUTH_POSE = [f"world_T_body_{r}{c}" for r in range(3) for c in range(4)]
TRUTH_VEL = ["velocity_body_mps_x", "velocity_body_mps_y", "velocity_body_mps_z"]
TRUTH_ANG = ["angular_velocity_body_radps_x", "angular_velocity_body_radps_y", "angular_velocity_body_radps_z"]


def truth_trajectory(table: pa.Table) -> Trajectory:
    """The simulator's `truth/trajectory` table as a Trajectory (1 kHz knots, truth velocities)."""
    t = table.column("t_ns").to_numpy().astype(np.int64)
    poses = np.tile(np.eye(4), (t.size, 1, 1))
    poses[:, :3, :] = np.column_stack([table.column(c).to_numpy() for c in TRUTH_POSE]).reshape(-1, 3, 4)
    lin = np.column_stack([table.column(c).to_numpy() for c in TRUTH_VEL])
    ang = np.column_stack([table.column(c).to_numpy() for c in TRUTH_ANG])
    return Trajectory(t, poses, lin, ang)


def _evo_traj(t_ns: np.ndarray, poses: np.ndarray):  # type: ignore[no-untyped-def]
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(poses_se3=[p for p in poses], timestamps=t_ns.astype(np.float64) / NS_PER_S)


def evaluate(est: Trajectory, truth: Trajectory) -> dict[str, float]:
    """Flat metric -> value of `est` against `truth` at the estimate's knot times (inside truth's span)."""
    import copy

    from evo.core import metrics

    lo, hi = truth.span_ns
    keep = (est.t_ns >= lo) & (est.t_ns <= hi)
    t = est.t_ns[keep]
    ref_poses = truth.poses_at(t)
    ref = _evo_traj(t, ref_poses)
    raw = _evo_traj(t, est.world_T_body[keep])
    aligned = copy.deepcopy(raw)
    aligned.align(ref, correct_scale=False)
    out: dict[str, float] = {}
    for rel, unit_name in ((metrics.PoseRelation.translation_part, "m"), (metrics.PoseRelation.rotation_angle_deg,
                                                                           "deg")):
        ape = metrics.APE(rel)
        ape.process_data((ref, aligned))
        out[f"ape_{'trans' if unit_name == 'm' else 'rot'}_rmse_{unit_name}"] = float(ape.get_statistic(
            metrics.StatisticsType.rmse))
    period_s = float(np.median(np.diff(t))) / NS_PER_S
    k = max(1, round(RPE_SHORT_S / period_s))
    path = float(ref.path_length)
    for label, delta, unit in ((f"{RPE_SHORT_S:g}s", k, metrics.Unit.frames),
                               (f"{RPE_LONG_M:g}m", RPE_LONG_M, metrics.Unit.meters)):
        if unit == metrics.Unit.meters and path < 1.5 * RPE_LONG_M:
            continue
        for rel, name in ((metrics.PoseRelation.translation_part, "trans_rms_m"),
                          (metrics.PoseRelation.rotation_angle_deg, "rot_rms_deg")):
            rpe = metrics.RPE(rel, delta=delta, delta_unit=unit, all_pairs=True)
            rpe.process_data((ref, raw))
            out[f"rpe_{label}_{name}"] = float(rpe.get_statistic(metrics.StatisticsType.rmse))
    if f"rpe_{RPE_LONG_M:g}m_trans_rms_m" in out:
        out["drift_pct"] = 100.0 * out[f"rpe_{RPE_LONG_M:g}m_trans_rms_m"] / RPE_LONG_M
    lin, ang = est.knot_velocities()
    tlin, tang = truth.velocities_at(t)
    out["velocity_rmse_mps"] = float(np.sqrt(np.mean(np.sum((lin[keep] - tlin) ** 2, axis=1))))
    out["angular_velocity_rmse_radps"] = float(np.sqrt(np.mean(np.sum((ang[keep] - tang) ** 2, axis=1))))
    out["path_length_m"] = path
    out["scans"] = float(t.size)
    return out


def aligned_positions(est: Trajectory, truth: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times ns, estimate positions after SE(3) alignment (N,3), truth positions (N,3)) for the QA figure."""
    import copy

    lo, hi = truth.span_ns
    keep = (est.t_ns >= lo) & (est.t_ns <= hi)
    t = est.t_ns[keep]
    ref = _evo_traj(t, truth.poses_at(t))
    aligned = copy.deepcopy(_evo_traj(t, est.world_T_body[keep]))
    aligned.align(ref, correct_scale=False)
    return t, np.asarray(aligned.positions_xyz), np.asarray(ref.positions_xyz)
