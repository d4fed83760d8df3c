"""The accuracy bound of issue 10 on a mini sequence no other test uses (seed 11), with the stage's defaults.

Issue 10 asks for: RPE over 0.2 s at most 0.02 deg rotation and 1 cm translation RMS, drift at most 1 % of
distance, body velocity RMSE at most 0.05 m/s. All four are tested at the issue's numbers.

Measured on this sequence (seed 11, simulator with the OS1 datasheet range noise 1.5/3 cm + 1 % drop-out; scans
before the sync lock mapped), defaults, kiss-icp, RPE 0.2 s rotation / translation, drift, velocity RMSE:
    first pass:                           0.129 deg / 3.33 cm / 0.64 % / 0.166 m/s (APE rotation 0.93 deg)
    + IMU fusion and 2 refinement passes: 0.0043 deg / 0.41 cm / 0.34 % / 0.021 m/s (APE rotation 0.11 deg)
The previous refinement (gyro rotation with a constant bias, white-jerk positions) reached 0.0162 deg / 1.02 cm
/ 0.54 % / 0.0495 m/s: it kept the first pass's pitch drift (0.07 deg/s, APE rotation 0.87 deg), which the
accelerometer's gravity now removes. On the seed-0 mini sequence the defaults give 0.0063 deg / 0.46 cm / 0.44 %
/ 0.023 m/s.
"""

from __future__ import annotations

import json
from pathlib import Path

RPE_ROT_DEG = 0.02  # the issue's bounds
RPE_TRANS_M = 0.01
DRIFT_PCT = 1.0
VELOCITY_MPS = 0.05


def test_default_odometry_meets_the_bound(odo_default_run: Path) -> None:
    acc = json.loads((odo_default_run / "_manifest.json").read_text())["qa"]["accuracy"]
    final = {k.split("/")[-1]: v for k, v in acc.items() if k.startswith("kiss_icp/final/")}
    summary = {k: round(v, 5) for k, v in final.items()}
    assert final["rpe_0.2s_rot_rms_deg"] <= RPE_ROT_DEG, summary
    assert final["rpe_0.2s_trans_rms_m"] <= RPE_TRANS_M, summary
    assert final["drift_pct"] <= DRIFT_PCT, summary
    assert final["velocity_rmse_mps"] <= VELOCITY_MPS, summary
    # refinement must not make the first pass worse
    assert final["rpe_0.2s_trans_rms_m"] <= acc["kiss_icp/first_pass/rpe_0.2s_trans_rms_m"], summary
    assert final["rpe_0.2s_rot_rms_deg"] <= acc["kiss_icp/first_pass/rpe_0.2s_rot_rms_deg"], summary
    # gravity removes the first pass's roll / pitch drift
    assert final["ape_rot_rmse_deg"] <= 0.5 * acc["kiss_icp/first_pass/ape_rot_rmse_deg"], summary


def test_rko_lio_with_refinement_meets_the_issue_bound(odo_rko_run: Path) -> None:
    """rko-lio (VectorNav + LiDAR) + the same refinement meets all four of the issue's bounds on this sequence
    (measured 0.0040 deg / 0.30 cm / 0.25 % / 0.015 m/s)."""
    acc = json.loads((odo_rko_run / "_manifest.json").read_text())["qa"]["accuracy"]
    final = {k.split("/")[-1]: v for k, v in acc.items() if k.startswith("rko_lio/final/")}
    summary = {k: round(v, 5) for k, v in final.items()}
    assert final["rpe_0.2s_rot_rms_deg"] <= RPE_ROT_DEG, summary
    assert final["rpe_0.2s_trans_rms_m"] <= RPE_TRANS_M, summary
    assert final["drift_pct"] <= DRIFT_PCT, summary
    assert final["velocity_rmse_mps"] <= VELOCITY_MPS, summary
