"""The odometry stage on the mini recording: outputs, read API, report, errors, rko-lio (slow)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import OctoError
from stages.odometry import STAGE, api
from stages.odometry.params import OdometryParams
from tests.helpers.stage_runs import odometry

STEP_METRICS = {"ape_trans_rmse_m", "ape_rot_rmse_deg", "rpe_0.2s_trans_rms_m", "rpe_0.2s_rot_rms_deg",
                "rpe_10m_trans_rms_m", "rpe_10m_rot_rms_deg", "drift_pct", "velocity_rmse_mps"}


def test_declaration() -> None:
    assert STAGE.name == "odometry" and STAGE.output == "odometry" and STAGE.command == "odometry"
    assert [(i.name, i.source, i.subpath, i.required) for i in STAGE.inputs] == [
        ("decoded", "decoded", "", True), ("synced", "synced", "", True), ("rig", "raw", "rig", True),
        ("truth", "raw", "truth", False)]
    assert STAGE.default_params() == OdometryParams()


def test_outputs_and_read_api(odo_first_pass_run: Path) -> None:
    manifest = json.loads((odo_first_pass_run / "_manifest.json").read_text())
    poses = api.poses_table(odo_first_pass_run)
    n = poses.num_rows
    assert n > 100 and {"t_ns", "world_T_body_00", "world_T_body_33", "velocity_body_mps_x",
                        "angular_velocity_body_radps_z"} <= set(poses.column_names)
    # the scans before the Ouster's sync lock have no column times today: skipped, counted, warned
    skipped = manifest["streams"]["input"]["counts"].get("skipped_no_column_times", 0)
    assert any("skipped" in w for w in manifest["warnings"]) == (skipped > 0)
    traj = api.trajectory(odo_first_pass_run)
    lo, hi = api.trajectory_span(odo_first_pass_run)
    t = np.linspace(lo, hi, 57).astype(np.int64)
    P = traj.poses_at(t)
    assert P.shape == (57, 4, 4) and np.allclose(P[:, 3], [0, 0, 0, 1])
    assert np.allclose(np.linalg.det(P[:, :3, :3]), 1.0)
    assert np.allclose(traj.poses_at(np.array([lo]))[0], np.eye(4), atol=1e-9)  # world = first body pose
    v, w = traj.velocities_at(t)
    assert v.shape == w.shape == (57, 3) and np.abs(v[:, 0]).max() > 3.0  # driving forward (+x)
    with pytest.raises(OctoError, match="outside its span"):
        traj.poses_at(np.array([hi + 1]))
    index = api.scan_index(odo_first_pass_run)
    assert index.num_rows == n and len(manifest["streams"]["scans"]["files"]) == -(-n // 16)
    scans = list(api.iter_deskewed_scans(odo_first_pass_run))
    assert [s.scan for s in scans] == poses.column("scan").to_pylist()
    s = api.read_deskewed_scan(odo_first_pass_run, scans[40].scan)
    assert s.xyz_body_m.shape == (64, 1024, 3) and s.xyz_body_m.dtype == np.float32 and s.valid.dtype == bool
    assert s.valid.sum() == index.column("n_valid")[40].as_py() > 10_000
    assert np.isfinite(s.xyz_body_m[s.valid]).all() and not s.xyz_body_m[~s.valid].any()
    by_number = api.DeskewedScans(odo_first_pass_run)  # random access, chunks cached: same scans as iterating
    for i in np.random.default_rng(0).permutation(len(scans))[:12].tolist() + [0, 1, n - 1]:
        got = by_number[scans[i].scan]
        assert got.t_ns == scans[i].t_ns and np.array_equal(got.xyz_body_m, scans[i].xyz_body_m)
        assert np.array_equal(got.valid, scans[i].valid)
    with pytest.raises(KeyError, match="no deskewed scan"):
        by_number[-1]
    qa = manifest["qa"]
    assert all(isinstance(v, float) for v in qa["accuracy"].values())
    assert {f"kiss_icp/first_pass/{m}" for m in STEP_METRICS} <= set(qa["accuracy"])
    for rel in qa["figures"].values():
        assert (odo_first_pass_run / rel).stat().st_size > 10_000
    report = api.odometry_report(odo_first_pass_run)
    assert report["backend"] == "kiss_icp" and set(report["accuracy"]) == {"first_pass", "final"}


def test_deskewed_scans_match_the_true_points(mini_run: Path, odo_mini_synced: tuple[Path, Path],
                                             odo_first_pass_run: Path) -> None:
    """A deskewed scan (body frame at its t_ns) against the true hit points brought to the same frame with the
    true trajectory: only the intra-scan deskew error and the simulated range noise (1.5-3 cm) remain."""
    from stages.decode import api as decoded_api
    from stages.odometry.evaluate import truth_trajectory
    from stages.odometry.points import ScanGeometry
    from stages.odometry.se3 import inv
    from stages.simulate import api as sim_api

    decoded, _ = odo_mini_synced
    run = sim_api.open_truth(mini_run)
    truth = truth_trajectory(sim_api.truth_table(run, "trajectory"))
    geo = ScanGeometry.from_sensor_info(decoded_api.lidar_sensor_info(decoded, "lidar"))
    frame_ids = decoded_api.lidar_scan_index(decoded, "lidar").column("frame_id").to_pylist()
    from pipeline.rig_bundle import load_rig

    body_T_lidar = np.asarray(load_rig(mini_run / "rig").rig.sensors["lidar"].body_T_sensor).reshape(4, 4)
    index = api.scan_index(odo_first_pass_run).to_pydict()
    for pos in (len(index["scan"]) // 2, (3 * len(index["scan"])) // 4):  # while driving
        scan = api.read_deskewed_scan(odo_first_pass_run, index["scan"][pos])
        true = run.npz("truth/lidar/scans", f"scan_{frame_ids[scan.scan]:06d}")
        r_mm = np.where(np.isfinite(true["range_m"]), true["range_m"], 0.0) * 1000.0
        p_lidar = geo.xyz(r_mm)  # (H,W,3) true points, sensor frame, at their column's time
        world_T_lidar = truth.poses_at(true["column_t_ns"]) @ body_T_lidar
        p_world = np.einsum("wij,hwj->hwi", world_T_lidar[:, :3, :3], p_lidar) + world_T_lidar[None, :, :3, 3]
        ref = inv(truth.poses_at(np.array([scan.t_ns]))[0])
        p_body = p_world @ ref[:3, :3].T + ref[:3, 3]
        use = scan.valid & np.isfinite(true["range_m"]) & (true["range_m"] < 40.0)
        err = np.linalg.norm(scan.xyz_body_m[use] - p_body[use], axis=1)
        assert use.sum() > 10_000 and np.median(err) < 0.03, (pos, float(np.median(err)))


def test_too_few_scans_is_a_clear_error(mini_run: Path, odo_mini_synced: tuple[Path, Path], tmp_path: Path) -> None:
    decoded, synced = odo_mini_synced
    with pytest.raises(OctoError, match="min_scans"):
        odometry(mini_run, decoded, synced, tmp_path / "odo", replace(OdometryParams(), min_scans=100_000))
    assert not (tmp_path / "odo").exists()


def test_rko_lio_backend_gives_the_same_report(mini_run: Path, odo_mini_synced: tuple[Path, Path],
                                               tmp_path: Path) -> None:
    decoded, synced = odo_mini_synced
    params = replace(OdometryParams(), backend="rko_lio", refine_passes=0, write_scans=False, figure=False)
    out = odometry(mini_run, decoded, synced, tmp_path / "odo", params)
    acc = json.loads((out / "_manifest.json").read_text())["qa"]["accuracy"]
    assert {f"rko_lio/first_pass/{m}" for m in STEP_METRICS} <= set(acc)
    assert api.poses_table(out).num_rows > 100
