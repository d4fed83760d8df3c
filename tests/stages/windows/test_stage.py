"""The windows of the seed-11 mini sequence against the simulator's truth: ego-motion targets, the IMU on its
uniform grid, the forward LiDAR crop, splits and strides; and the datasets over them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.rig_bundle import load_rig
from stages.odometry import api as odometry_api
from stages.odometry.evaluate import truth_trajectory
from stages.simulate.api import open_truth, truth_table
from stages.windows.api import FrameDataset, WindowDataset, geometry, input_statistics, open_windows, windows_table
from stages.windows.images import destagger
from stages.windows.params import WindowsParams
from stages.windows.plan import imu_grid_ns

P = WindowsParams()


@pytest.fixture(scope="module")
def table(windows_seed11_run: Path) -> dict[str, list]:
    return windows_table(windows_seed11_run).to_pydict()


@pytest.fixture(scope="module")
def truth(odo_seed11_run: Path):  # type: ignore[no-untyped-def]
    return truth_trajectory(truth_table(open_truth(odo_seed11_run / "truth"), "trajectory"))


def test_every_split_has_windows_and_none_crosses_a_split_block(table: dict[str, list],
                                                                windows_seed11_run: Path) -> None:
    splits = np.array(table["split"])
    for split in ("train", "val", "test"):
        assert np.sum(splits == split) >= 1, split
    assert np.sum(splits == "train") >= 8
    counts = open_windows(windows_seed11_run).streams["windows"]["counts"]
    assert counts["train"] == np.sum(splits == "train")
    slot = np.array(table["slot_t_ns"])
    assert np.all(np.abs(np.diff(slot, axis=1) - 200e6) <= 55e6)  # 2 scans apart, each paired within 5 ms + jitter
    assert np.all(np.diff(np.array(table["scan"]), axis=1) == 2)
    for split, stride_s in (("train", P.train_stride_s), ("val", P.eval_stride_s), ("test", P.eval_stride_s)):
        starts = slot[splits == split, 0]
        assert np.all(np.diff(starts) >= (stride_s - 0.05) * 1e9), split
    held = slot[splits != "train"].ravel()
    assert np.unique(held).size == held.size
    train_frames, held_frames = set(slot[splits == "train"].ravel()), set(held)
    assert not train_frames & held_frames
    assert np.mean(np.array(table["gt_frame"]) >= 0) >= 0.9  # ground truth referenced for (nearly) every slot


def test_ego_motion_targets_match_truth(windows_seed11_run: Path, table: dict[str, list], truth) -> None:  # type: ignore[no-untyped-def]
    ds = WindowDataset([windows_seed11_run], ["train", "val", "test"])
    trans_err, speed_err = [], []
    for i in range(len(ds)):
        item = ds[i]
        t = np.array(table["slot_t_ns"][i], np.int64)
        P_true = truth.poses_at(t)
        rel_true = np.linalg.inv(P_true[0]) @ P_true
        trans_err.append(np.linalg.norm(item["first_T_slot"].numpy()[:, :3, 3] - rel_true[:, :3, 3], axis=1))
        lin, _ = truth.velocities_at(t)
        speed_err.append(item["speed_mps"].numpy() - np.linalg.norm(lin, axis=1))
    trans, speed = np.concatenate(trans_err), np.concatenate(speed_err)
    # odometry's error over at most 1.4 s of travel (about 14 m); a wrong frame or time would be metres off
    assert np.percentile(trans, 95) < 0.10, np.percentile(trans, [50, 95])
    assert np.sqrt(np.mean(speed ** 2)) < 0.1


def test_imu_is_the_body_frame_motion_on_a_uniform_grid(windows_seed11_run: Path, table: dict[str, list],
                                                       truth) -> None:  # type: ignore[no-untyped-def]
    ds = WindowDataset([windows_seed11_run], ["train", "val", "test"], arrays=("imu",))
    samples = round(P.imu_window_s * P.imu_rate_hz)
    gyro_err, accel_z = [], []
    for i in range(len(ds)):
        imu = ds[i]["imu"].numpy()
        assert imu.shape == (samples, 6)
        grid = imu_grid_ns(int(table["imu_t0_ns"][i]), samples, int(P.imu_window_s * 1e9))
        centre = (table["slot_t_ns"][i][0] + table["slot_t_ns"][i][-1]) / 2
        assert abs((grid[0] + grid[-1] + 2.5e6) / 2 - centre) < 1e6
        _, w = truth.velocities_at(grid)
        gyro_err.append(imu[:, 3:] - w)
        accel_z.append(imu[:, 2])
    gyro = np.concatenate(gyro_err)
    # body-frame gyro = truth angular velocity up to the simulated noise and bias (a wrong axis is ~0.2 rad/s off)
    assert np.sqrt(np.mean(gyro ** 2)) < 0.01, np.sqrt(np.mean(gyro ** 2, axis=0))
    assert abs(np.mean(np.concatenate(accel_z)) - 9.81) < 0.3  # gravity's reaction along body +z


def test_lidar_crop_is_the_forward_quarter_left_to_right(windows_seed11_run: Path, odo_default_run: Path,
                                                         odo_seed11_run: Path) -> None:
    """The kept columns' azimuths, seen from the LiDAR in the body axes (rig.yaml), on the first scan (at rest)."""
    geo = geometry(windows_seed11_run)
    cols = geo["lidar_columns"]
    rig = load_rig(odo_seed11_run / "rig").rig
    origin = np.asarray(rig.sensors["lidar"].body_T_sensor, np.float64).reshape(4, 4)[:3, 3]
    scan = next(odometry_api.iter_deskewed_scans(odo_default_run))
    xyz = destagger(scan.xyz_body_m - origin, geo["pixel_shift_by_row"])
    valid = destagger(scan.valid, geo["pixel_shift_by_row"])
    az = np.degrees(np.arctan2(xyz[..., 1], xyz[..., 0]))
    col_az = np.array([np.median(az[valid[:, c], c]) for c in cols])
    assert cols.size == round(xyz.shape[1] * P.lidar_fov_deg / 360)
    assert abs(col_az[cols.size // 2]) < 1.0
    assert np.all(np.diff(col_az) < 0)
    assert col_az[0] > 44 and col_az[-1] < -44
    stored = WindowDataset([windows_seed11_run], ["train", "val", "test"], arrays=("lidar_range_m",))[0]
    assert stored["lidar_range_m"].shape[-1] == cols.size


def test_frame_datasets_give_distinct_frames_and_work_with_worker_processes(windows_seed11_run: Path) -> None:
    for modality in ("rgb", "events", "lidar", "imu"):
        stats = input_statistics([windows_seed11_run], modality)  # type: ignore[arg-type]
        ds = FrameDataset([windows_seed11_run], "train", modality, stats)  # type: ignore[arg-type]
        assert len(set(ds.times)) == len(ds) > 0
        x, prov = ds[0]
        assert x.dtype == torch.float32 and prov["sequence"] == "seed11"
        if modality in ("events", "imu"):  # scaled to unit RMS on the training split
            all_x = torch.stack([ds[i][0] for i in range(len(ds))])
            rms = all_x.pow(2).mean(dim=(0, 2, 3) if modality == "events" else (0, 2)).sqrt()
            torch.testing.assert_close(rms, torch.ones_like(rms), rtol=0.02, atol=0.0)
        if modality == "imu":  # each window's own mean removed (the paper's "removing the mean")
            torch.testing.assert_close(all_x.mean(dim=2), torch.zeros(len(ds), 6), rtol=0.0, atol=1e-5)
    rgb = FrameDataset([windows_seed11_run], "train", "rgb")
    assert float(rgb[0][0].min()) >= -1.0 and float(rgb[0][0].max()) <= 1.0
    loader = torch.utils.data.DataLoader(rgb, batch_size=4, num_workers=2)
    batched = torch.cat([b[0] for b in loader])
    torch.testing.assert_close(batched, torch.stack([rgb[i][0] for i in range(len(rgb))]))


def _raw_samples(table: dict[str, list], imu_t_ns: np.ndarray, w: int) -> dict[str, set[int]]:
    """The raw samples window `w` reads, per sensor: its scans, RGB frames and event readouts, and the IMU
    samples linear interpolation onto its grid touches (both neighbours of a grid time, one where it hits a
    sample exactly)."""
    grid = imu_grid_ns(int(table["imu_t0_ns"][w]), round(P.imu_window_s * P.imu_rate_hz), int(P.imu_window_s * 1e9))
    left = np.searchsorted(imu_t_ns, grid, side="right") - 1
    exact = imu_t_ns[left] == grid
    imu = set(left.tolist()) | set((left + 1)[~exact].tolist())
    return {"scan": set(table["scan"][w]), "rgb": set(table["rgb_frame"][w]), "events": set(table["event_frame"][w]),
            "imu": imu}


def test_no_raw_sample_feeds_two_splits_and_held_out_windows_share_nothing(
        table: dict[str, list], windows_seed11_run: Path, odo_seed11_synced: tuple[Path, Path]) -> None:
    from stages.clock_sync.api import read_synced_table

    sensors = open_windows(windows_seed11_run).streams["windows"]["info"]["sensors"]
    imu_t = np.sort(read_synced_table(odo_seed11_synced[1], f"{sensors['imu']}/imu", ["t_ns"])
                    .column("t_ns").to_numpy().astype(np.int64))
    splits = table["split"]
    used = [_raw_samples(table, imu_t, w) for w in range(len(splits))]
    checked = 0
    for a in range(len(splits)):
        for b in range(a + 1, len(splits)):
            if splits[a] == splits[b] == "train":
                continue  # training windows may overlap (0.4 s stride)
            checked += 1
            for sensor in used[a]:
                shared = used[a][sensor] & used[b][sensor]
                assert not shared, (a, splits[a], b, splits[b], sensor, sorted(shared)[:4])
    # every train/held-out pair and the held-out pairs (here one val and one test window: several windows of one
    # held-out split are checked on hand-made time bases in test_plan.py)
    assert checked >= 2 * splits.count("train")
