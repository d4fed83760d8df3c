"""Depth/flow truth at the LiDAR sample times: which frames, which cameras, geometry, flow, and the read API."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.camera_geometry import RectifiedCamera, rectified_cameras
from pipeline.rig_bundle import load_rig
from pipeline.shards import ShardSet
from stages.simulate.api import (
    open_truth,
    read_truth_depth,
    recording_span_ns,
    truth_body_poses,
    truth_depth_frames,
    truth_table,
)
from stages.simulate.presets import get_preset
from stages.simulate.schedule import DEPTH_TRUTH_MAX_GAP_NS, LidarSchedule, nearest_frames, scan_column_times_ns
from stages.simulate.trajectory import Trajectory

RGB, EVENT = "cam0", "event_camera_0"  # the mini preset's cameras, both role left


@pytest.fixture(scope="module")
def run(mini_run: Path) -> ShardSet:
    return open_truth(mini_run)


@pytest.fixture(scope="module")
def rect(mini_run: Path) -> dict[str, RectifiedCamera]:
    """The rectified cameras of the rig bundle the simulator wrote (read back from rig.yaml)."""
    bundle = load_rig(mini_run / "rig")
    out = rectified_cameras(bundle.rig, "rig.yaml", "flir_camera", [RGB], "auto", "test")
    out.update(rectified_cameras(bundle.rig, "rig.yaml", "event_camera", [EVENT], "auto", "test"))
    return out


def _sample_keys(run: ShardSet, n: int = 4) -> list[int]:
    keys = truth_depth_frames(run, RGB)
    return [int(k) for k in keys[np.linspace(0, keys.size - 1, n).round().astype(int)]]


def _pixels(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    return np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))


def _backproject(depth_m: np.ndarray, K: np.ndarray, world_T_rect: np.ndarray) -> np.ndarray:
    """(H, W, 3) world points of a z-depth image (NaN where there is no hit)."""
    u, v = _pixels(depth_m.shape[1], depth_m.shape[0])
    z = np.where(np.isfinite(depth_m), depth_m.astype(np.float64), np.nan)
    p = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)
    return p @ world_T_rect[:3, :3].T + world_T_rect[:3, 3]


def _project(p_world: np.ndarray, K: np.ndarray, world_T_rect: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (..., 2) and z-depth (...) of world points in a rectified camera."""
    inv = np.linalg.inv(world_T_rect)
    p = p_world @ inv[:3, :3].T + inv[:3, 3]
    with np.errstate(invalid="ignore", divide="ignore"):
        uv = np.stack([K[0, 0] * p[..., 0] / p[..., 2] + K[0, 2], K[1, 1] * p[..., 1] / p[..., 2] + K[1, 2]], -1)
    return uv, p[..., 2]


def test_truth_frames_are_the_left_frames_nearest_each_true_scan_end(run: ShardSet) -> None:
    index = truth_table(run, "lidar/index").to_pydict()
    frames = truth_table(run, f"{RGB}/frames", ["frame", "t_mid_ns"]).to_pydict()
    t_mid = np.asarray(frames["t_mid_ns"], np.int64)
    assert frames["frame"] == list(range(t_mid.size))
    ends = np.asarray(index["last_column_t_ns"], np.int64)
    scan = run.npz("truth/lidar/scans", f"scan_{index['frame_id'][5]:06d}")
    assert scan["column_t_ns"][-1] == ends[5]  # the index holds the true main time of the last column
    gaps = np.abs(t_mid[None, :] - ends[:, None])
    nearest = np.argmin(gaps, axis=1)  # the first (earlier) frame on a tie
    near = gaps[np.arange(ends.size), nearest] <= DEPTH_TRUTH_MAX_GAP_NS
    expected = np.unique(nearest[near])
    assert expected.size == near.sum() > 100  # one frame per scan: no two scans share one
    # the scans without a frame are those before the trigger starts (main second 0) or after the last frame
    assert np.all((ends[~near] < t_mid[0]) | (ends[~near] > t_mid[-1]))
    for camera in (RGB, EVENT):
        np.testing.assert_array_equal(truth_depth_frames(run, camera), expected)
    for key in _sample_keys(run, 6):
        truth = read_truth_depth(run, RGB, key)
        assert truth.frame == key and truth.t_ns == t_mid[key]
        assert key + 1 == t_mid.size or truth.t_next_ns == t_mid[key + 1]
    assert truth_depth_frames(run, "no_such_camera").size == 0
    with pytest.raises(ValueError, match="no depth/flow truth at frame"):
        read_truth_depth(run, RGB, int(expected[0]) + 1)
    with pytest.raises(ValueError, match="cameras with it"):
        read_truth_depth(run, "no_such_camera", int(expected[0]))


def test_nearest_frames_take_the_earlier_frame_on_a_tie_and_none_beyond_the_gap() -> None:
    t_mid = np.arange(0, 1000, 10, dtype=np.int64)
    ends = np.array([-51, -50, 5, 6, 994, 1040, 1041])
    np.testing.assert_array_equal(nearest_frames(ends, t_mid, 50), [-1, 0, 0, 1, 99, 99, -1])
    schedule = LidarSchedule.draw(0, 1_000_000_000, 1024, 10, np.random.default_rng(0))
    assert schedule.start_ns.size == 10 and 0 <= schedule.start_ns[0] < schedule.period_ns
    np.testing.assert_array_equal(schedule.end_ns, [schedule.column_times_ns(i)[-1] for i in range(10)])
    np.testing.assert_array_equal(schedule.column_times_ns(3), scan_column_times_ns(schedule.start_ns[3], 1024, 10))


def test_each_camera_has_truth_in_its_own_rectified_camera(run: ShardSet, rect: dict[str, RectifiedCamera]) -> None:
    preset = get_preset("mini")
    sizes = {c.name: (c.height, c.width) for c in preset.rgb_cameras + preset.event_cameras}
    for key in _sample_keys(run, 2):
        for camera in (RGB, EVENT):
            truth = read_truth_depth(run, camera, key)
            cam = rect[camera]
            assert cam.mode == "undistort"  # mini: one camera of each kind
            np.testing.assert_array_equal(truth.K, cam.K)
            np.testing.assert_array_equal(truth.rect_R_cam, cam.rect_R_cam)
            assert truth.depth_m.shape == truth.dynamic_mask.shape == sizes[camera]
            assert truth.flow_px.shape == (*sizes[camera], 2) and truth.depth_m.dtype == np.float32
            pose = truth_body_poses(run, truth.t_ns)[0] @ cam.body_T_rect
            np.testing.assert_allclose(truth.world_T_rect, pose, atol=1e-6)
            assert np.isfinite(truth.depth_m).mean() > 0.3
    assert read_truth_depth(run, EVENT, key).K[0, 0] != read_truth_depth(run, RGB, key).K[0, 0]


def test_depth_of_one_camera_reprojects_onto_the_depth_of_another(run: ShardSet) -> None:
    """cam0's truth points, projected into event_camera_0's truth at the same key, land on its surfaces: the
    event camera's own back-projected points, interpolated at the projected sub-pixel position, are the same
    points (a wrong pose, rotation or K moves them by centimetres)."""
    for key in _sample_keys(run, 3):
        a, b = read_truth_depth(run, RGB, key), read_truth_depth(run, EVENT, key)
        assert a.t_ns == b.t_ns
        p_a = _backproject(a.depth_m, a.K, a.world_T_rect)[np.isfinite(a.depth_m) & (a.depth_m < 30)]
        p_b = _backproject(b.depth_m, b.K, b.world_T_rect)
        uv, z = _project(p_a, b.K, b.world_T_rect)
        h, w = b.depth_m.shape
        inside = (z > 0.5) & (uv[:, 0] >= 0) & (uv[:, 0] < w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < h - 1)
        uv, pts = uv[inside], p_a[inside]
        u0, v0 = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        fu, fv = (uv[:, 0] - u0)[:, None], (uv[:, 1] - v0)[:, None]
        corners = [p_b[v0, u0], p_b[v0, u0 + 1], p_b[v0 + 1, u0], p_b[v0 + 1, u0 + 1]]
        cz = np.stack([b.depth_m[v0, u0], b.depth_m[v0, u0 + 1], b.depth_m[v0 + 1, u0], b.depth_m[v0 + 1, u0 + 1]])
        smooth = np.all(np.isfinite(cz), axis=0) & (np.ptp(cz, axis=0) < 0.02 * np.min(cz, axis=0))
        interp = ((1 - fu) * (1 - fv) * corners[0] + fu * (1 - fv) * corners[1] + (1 - fu) * fv * corners[2]
                  + fu * fv * corners[3])
        err = np.linalg.norm(interp - pts, axis=1)[smooth] / np.linalg.norm(pts - a.world_T_rect[:3, 3], axis=1)[smooth]
        assert smooth.sum() > 0.5 * inside.sum()
        # relative to the distance; about 1.5e-5 and 5e-5 here, while shifting the event camera's pose by 1 cm
        # sideways gives a 90 % quantile of 1e-3, by 1 cm forward a median of 3.5e-4, rolling it by 0.1 deg 1e-3
        assert np.median(err) < 5e-5 and np.quantile(err, 0.9) < 2e-4


def test_truth_body_poses_are_the_trajectory_rows_at_knots_and_smooth_between(run: ShardSet) -> None:
    traj = truth_table(run, "trajectory").to_pydict()
    t = np.asarray(traj["t_ns"], np.int64)
    rows = np.stack([np.asarray(traj[f"world_T_body_{r}{c}"]) for r in range(3) for c in range(4)], 1)
    pick = np.r_[0, np.arange(1, t.size - 1, 997), t.size - 1]
    poses = truth_body_poses(run, t[pick])
    np.testing.assert_array_equal(poses[:, :3, :].reshape(-1, 12), rows[pick])
    np.testing.assert_array_equal(poses[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (pick.size, 1)))
    t0, t1 = recording_span_ns(run)
    drive = Trajectory(0, (t1 - t0) / 1e9, t0_ns=t0)  # mini_run: seed 0
    between = t[:-1:7] + np.random.default_rng(0).integers(1, t[1] - t[0], t[:-1:7].size)
    got, exact = truth_body_poses(run, between), drive.world_T_body(between)
    assert np.abs(got[:, :3, 3] - exact[:, :3, 3]).max() < 1e-6
    assert np.abs(got[:, :3, :3] - exact[:, :3, :3]).max() < 1e-6
    np.testing.assert_allclose(np.swapaxes(got[:, :3, :3], 1, 2) @ got[:, :3, :3], np.broadcast_to(np.eye(3), (
        between.size, 3, 3)), atol=1e-12)
    with pytest.raises(ValueError, match=rf"outside the truth trajectory's span \[{t[0]}, {t[-1]}\]"):
        truth_body_poses(run, np.array([t[0], t[-1] + 1]))


def test_flow_truth_is_the_reprojection_of_static_points_into_the_next_frame(run: ShardSet,
                                                                           rect: dict[str, RectifiedCamera]) -> None:
    largest = 0.0
    for key in _sample_keys(run, 4):
        for camera in (RGB, EVENT):
            truth = read_truth_depth(run, camera, key)
            p = _backproject(truth.depth_m, truth.K, truth.world_T_rect)
            world_T_next = truth_body_poses(run, truth.t_next_ns)[0] @ rect[camera].body_T_rect
            uv, _ = _project(p, truth.K, world_T_next)
            u, v = _pixels(truth.depth_m.shape[1], truth.depth_m.shape[0])
            flow = uv - np.stack([u, v], axis=-1)
            static = np.isfinite(truth.depth_m) & ~truth.dynamic_mask & np.isfinite(truth.flow_px).all(-1)
            assert static.mean() > 0.3
            assert np.abs(flow[static] - truth.flow_px[static]).max() < 0.01
            largest = max(largest, float(np.abs(truth.flow_px[static]).max()))
    assert largest > 2.0  # the car moves (it rests at the start and the end): the check is not trivial
