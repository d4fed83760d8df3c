"""The issue's accuracy bounds on the seed-11 mini sequence (noisy LiDAR, our own odometry), per camera: depth
median abs-rel <= 0.3 %, outliers <= 1 % of valid pixels, coverage >= the reference method's on the same frames;
flow EPE on static pixels <= 0.1 px median and 0.3 px mean over one frame, <= 0.5 px median over 0.2 s; >= 95 % of
dynamic LiDAR points removed and >= 97 % of static ones kept."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from stages.ground_truth.api import cameras, frames_table, ground_truth_report
from stages.ground_truth.params import GroundTruthParams

GAP = GroundTruthParams().flow_gap_frames
REF_GAP = GroundTruthParams().reference_flow_gap_scans


def _metrics(gt: Path) -> dict[str, Any]:
    return dict(ground_truth_report(gt)["metrics"])


def test_every_camera_is_scored_by_both_methods(gt_seed11_run: Path) -> None:
    metrics = _metrics(gt_seed11_run)
    cams = cameras(gt_seed11_run)
    assert len(cams) >= 2  # the left RGB camera and the event camera(s)
    for cam in cams:
        assert set(metrics[cam]) == {"ours", "reference"}
        assert metrics[cam]["ours"]["frames"] == metrics[cam]["reference"]["frames"] >= 30


@pytest.mark.parametrize("camera_index", [0, 1])
def test_depth_meets_the_bounds_and_covers_at_least_the_reference(gt_seed11_run: Path, camera_index: int) -> None:
    cam = cameras(gt_seed11_run)[camera_index]
    ours, ref = _metrics(gt_seed11_run)[cam]["ours"], _metrics(gt_seed11_run)[cam]["reference"]
    assert ours["depth_median_abs_rel"] <= 0.003, (cam, ours)
    assert ours["depth_outlier_rate"] <= 0.01, (cam, ours)
    assert ours["coverage"] >= ref["coverage"], (cam, ours["coverage"], ref["coverage"])
    assert ours["coverage"] >= 0.2, (cam, ours)
    # the reference's known faults (truncated pixel coordinates, far surfaces seen through near ones) show
    assert ref["depth_outlier_rate"] > 2 * ours["depth_outlier_rate"], (cam, ours, ref)
    assert ref["depth_median_abs_rel"] > ours["depth_median_abs_rel"], (cam, ours, ref)


@pytest.mark.parametrize("camera_index", [0, 1])
def test_flow_meets_the_bounds(gt_seed11_run: Path, camera_index: int) -> None:
    cam = cameras(gt_seed11_run)[camera_index]
    ours = _metrics(gt_seed11_run)[cam]["ours"]
    assert ours["flow_gap1_pixels"] > 1e5
    assert ours["flow_gap1_epe_median"] <= 0.1, (cam, ours)
    assert ours["flow_gap1_epe_mean"] <= 0.3, (cam, ours)
    frames = frames_table(gt_seed11_run, cam).to_pydict()
    gap_s = (np.asarray(frames["flow_t_ns"]) - np.asarray(frames["t_ns"])) / 1e9
    assert np.allclose(gap_s, 0.2, atol=0.011)  # the reference's two-scan (0.2 s) gap
    assert ours[f"flow_gap{GAP}_epe_median"] <= 0.5, (cam, ours)
    assert f"flow_gap{REF_GAP}scans_epe_median" in _metrics(gt_seed11_run)[cam]["reference"]


def test_dynamic_points_removed_and_static_points_kept(gt_seed11_run: Path) -> None:
    dyn = _metrics(gt_seed11_run)["dynamic_points"]
    assert dyn["dynamic_points"] > 1000  # the sequence has moving cars in view
    assert dyn["dynamic_removed_rate"] >= 0.95, dyn
    assert dyn["static_kept_rate"] >= 0.97, dyn
