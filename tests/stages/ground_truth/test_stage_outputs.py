"""The ground-truth stage's outputs on the seed-11 mini sequence: samples, chunked shards, frames table, the read
API, the stored encodings, QA figures; and its bad-input errors."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import ConfigError, OctoError
from pipeline.shards import open_shards
from stages.clock_sync import api as synced_api
from stages.ground_truth.api import cameras, frames_table, iter_frames, read_at, read_frame
from stages.ground_truth.params import GroundTruthParams
from stages.ground_truth.stage import run
from stages.odometry import api as odometry_api


def test_one_sample_per_scan_at_the_nearest_left_frame(gt_seed11_run: Path, odo_default_run: Path,
                                                       odo_seed11_synced: tuple[Path, Path]) -> None:
    """Default sample rule: each scan's nearest left RGB frame (within 50 ms); depth at the frame's own time."""
    scan_t = odometry_api.scan_index(odo_default_run).column("t_ns").to_numpy()
    frames = synced_api.read_synced_table(odo_seed11_synced[1], "cam0/frames", ["frame", "t_ns"]).to_pydict()
    frame_t = dict(zip(frames["frame"], frames["t_ns"], strict=True))
    table = frames_table(gt_seed11_run, "cam0").to_pydict()
    manifest = json.loads((gt_seed11_run / "_manifest.json").read_text())
    counts = manifest["streams"]["samples"].get("counts", {})
    all_frame_t = np.asarray(frames["t_ns"])
    paired = np.min(np.abs(scan_t[:, None] - all_frame_t[None, :]), axis=1) <= 50_000_000
    assert counts["scans_without_frame"] == int((~paired).sum())  # scans before the cameras start
    assert len(table["frame"]) == int(paired.sum()) - counts["scans_sharing_a_frame"] - \
        counts["frames_outside_trajectory"] - counts["frames_without_flow_target"]
    assert len(table["frame"]) >= 100
    t = np.asarray(table["t_ns"])
    assert np.all(np.diff(t) > 0)
    assert all(frame_t[f] == ti for f, ti in zip(table["frame"], table["t_ns"], strict=True))
    scan_of = scan_t[np.argmin(np.abs(t[:, None] - scan_t[None, :]), axis=1)]
    gap_to_scan = np.abs(t - scan_of)
    nearest_gap = np.min(np.abs(scan_of[:, None] - all_frame_t[None, :]), axis=1)
    assert np.array_equal(gap_to_scan, nearest_gap)  # each sample is its scan's nearest frame
    assert np.median(gap_to_scan) <= 5_000_000  # 100 Hz frames: within half a period (but at the cameras' start)


def test_shards_hold_many_frames_and_the_table_points_into_them(gt_seed11_run: Path) -> None:
    shards = open_shards(gt_seed11_run, stage="ground_truth")
    p = GroundTruthParams()
    for cam in cameras(gt_seed11_run):
        files = shards.streams[f"{cam}/chunks"]["files"]
        table = frames_table(gt_seed11_run, cam).to_pydict()
        assert len(files) == -(-len(table["frame"]) // p.frames_per_chunk)
        d = shards.npz(f"{cam}/chunks", table["chunk"][3])
        i = table["index"][3]
        assert d["depth_cm"].dtype == np.uint16 and d["flow"].dtype == np.int16
        assert int(d["frame"][i]) == table["frame"][3]
        assert abs(float((d["depth_cm"][i] > 0).mean()) - table["coverage"][3]) < 1e-9
        assert int(d["flow_gap_frames"]) == p.flow_gap_frames and float(d["flow_scale"]) == 8.0
        # flow exactly where depth is (static scene flow from the stored depth), invalid elsewhere
        invalid = (d["flow"][i] == -32768).all(-1)
        assert np.array_equal(invalid, d["depth_cm"][i] == 0)


def test_read_api_by_frame_and_by_time(gt_seed11_run: Path) -> None:
    cam = cameras(gt_seed11_run)[1]
    table = frames_table(gt_seed11_run, cam).to_pydict()
    k = len(table["frame"]) // 2
    f = read_frame(gt_seed11_run, cam, table["frame"][k])
    assert f.frame == table["frame"][k] and f.t_ns == table["t_ns"][k]
    assert f.flow_frame == f.frame + GroundTruthParams().flow_gap_frames and f.flow_t_ns > f.t_ns
    assert f.depth_m.dtype == np.float32 and f.flow_px.shape == f.depth_m.shape + (2,)
    assert np.array_equal(np.isfinite(f.depth_m), np.isfinite(f.flow_px).all(-1))
    assert np.allclose(f.depth_m[np.isfinite(f.depth_m)] * 100, np.rint(f.depth_m[np.isfinite(f.depth_m)] * 100),
                       atol=1e-3)
    g = read_at(gt_seed11_run, cam, f.t_ns + 1_000_000)
    assert g.frame == f.frame and np.array_equal(g.depth_m, f.depth_m, equal_nan=True)
    with pytest.raises(OctoError, match="no labelled"):
        read_at(gt_seed11_run, cam, f.t_ns + 3_000_000_000_000)
    with pytest.raises(OctoError, match="has no labels"):
        read_frame(gt_seed11_run, cam, -5)
    first = next(iter_frames(gt_seed11_run, cam))
    assert first.frame == table["frame"][0]


def test_qa_figures_of_every_camera(gt_seed11_run: Path) -> None:
    manifest = json.loads((gt_seed11_run / "_manifest.json").read_text())
    figures = manifest["qa"]["figures"]
    assert len(figures) == len(cameras(gt_seed11_run))
    for rel in figures.values():
        assert (gt_seed11_run / rel).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_missing_inputs_and_inconsistent_params_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="missing inputs"):
        run(GroundTruthParams(), {"odometry": tmp_path, "synced": None, "decoded": None, "rig": None}, tmp_path / "o")
    with pytest.raises(ConfigError, match="sample: lidar"):
        run(replace(GroundTruthParams(), method="reference", sample="every_frame"), {}, tmp_path / "o")
    assert not (tmp_path / "o" / "_manifest.json").exists()
