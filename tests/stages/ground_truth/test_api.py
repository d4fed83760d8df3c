"""The ground-truth read API (`stages.ground_truth.api`) on a small output written by hand with the stage's own
writer (`writer.CameraShards` inside a `pipeline.shards.ShardWriter`, as stage.run does)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.camera_geometry import RectifiedCamera
from pipeline.errors import OctoError, ShardError
from pipeline.shards import ShardWriter
from schemas.rig import CameraModel
from stages.ground_truth.api import (
    cameras,
    frames_table,
    ground_truth_report,
    iter_frames,
    open_ground_truth,
    read_at,
    read_frame,
)
from stages.ground_truth.encoding import FLOW_INVALID
from stages.ground_truth.layout import STAGE_NAME
from stages.ground_truth.writer import CameraShards

H, W = 4, 5
GAP = 20
T0 = 1_700_000_000_000_000_000
FRAMES = (100, 110, 120)  # written in this (time) order, 2 frames per chunk -> chunks 0 and 1


def _camera(name: str, fx: float) -> RectifiedCamera:
    model = CameraModel(width=W, height=H, fx=fx, fy=fx, cx=2.0, cy=1.5, distortion=(0.0, 0.0, 0.0, 0.0, 0.0))
    K = np.array([[fx, 0.0, 2.0], [0.0, fx, 1.5], [0.0, 0.0, 1.0]])
    a = np.deg2rad(3.0)
    rect_R_cam = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    return RectifiedCamera(name, model, K, rect_R_cam, np.eye(4), "stereo")


def _depth_cm(k: int) -> np.ndarray:
    d = (np.arange(H * W, dtype=np.uint16).reshape(H, W) * 7 + 100 * (k + 1)).astype(np.uint16)
    d[0, 0] = 0  # no depth
    d[3, 4] = 65535
    return d


def _flow_i16(k: int) -> np.ndarray:
    f = np.zeros((H, W, 2), np.int16)
    f[..., 0] = 8 * (k + 1)  # +1 px per k
    f[..., 1] = -12  # -1.5 px
    f[1, 2] = FLOW_INVALID  # both channels invalid
    f[2, 3, 0] = FLOW_INVALID  # one channel only: the pixel is invalid too
    f[0, 1] = (32767, -32767)
    return f


def _t(frame: int) -> int:
    return T0 + frame * 10_000_000


@pytest.fixture(scope="module")
def gt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ground-truth output with cam0 (3 frames in 2 chunks) and event_camera_0 (1 frame)."""
    out = tmp_path_factory.mktemp("gt") / "ground_truth"
    with ShardWriter(out, STAGE_NAME, {"frames_per_chunk": 2}) as writer:
        shards = {name: CameraShards(writer, _camera(name, fx), 2, GAP)
                  for name, fx in (("cam0", 50.0), ("event_camera_0", 40.0))}
        for k, f in enumerate(FRAMES):
            dyn = np.zeros((H, W), bool)
            dyn[k, :] = True
            shards["cam0"].add(_depth_cm(k), _flow_i16(k), dyn, f, _t(f), f + GAP, _t(f + GAP), 10 + k, 500 + k)
        shards["event_camera_0"].add(_depth_cm(5), _flow_i16(5), np.ones((H, W), bool), 110, _t(110), 130,
                                     _t(130), 7, 501)
        for s in shards.values():
            s.flush()
        assert shards["cam0"].written == 3
    return out


def test_cameras_and_frames_table(gt: Path) -> None:
    """The labelled cameras, sorted; the frames table in time order with chunk/index of each frame and coverage."""
    assert cameras(gt) == ["cam0", "event_camera_0"]
    table = frames_table(gt, "cam0").to_pydict()
    assert table["frame"] == list(FRAMES)
    assert table["chunk"] == ["chunk_00000", "chunk_00000", "chunk_00001"]
    assert table["index"] == [0, 1, 0]
    assert table["flow_frame"] == [f + GAP for f in FRAMES]
    assert table["n_scans"] == [10, 11, 12] and table["lidar_scan"] == [500, 501, 502]
    np.testing.assert_allclose(table["coverage"], (H * W - 1) / (H * W))
    with pytest.raises(OctoError, match="cam1"):
        frames_table(gt, "cam1")


@pytest.mark.parametrize("k", [0, 1, 2])
def test_read_frame_decodes_what_was_written(gt: Path, k: int) -> None:
    """Depth uint16 cm -> float32 m (0 -> NaN), flow int16 / 8 -> float32 px (FLOW_INVALID in any channel -> NaN
    in both), mask, times, K and rect_R_cam, for frames in either chunk."""
    f = read_frame(gt, "cam0", FRAMES[k])
    assert (f.camera, f.frame, f.t_ns, f.flow_frame, f.flow_t_ns) == (
        "cam0", FRAMES[k], _t(FRAMES[k]), FRAMES[k] + GAP, _t(FRAMES[k] + GAP))
    assert f.depth_m.dtype == np.float32 and f.depth_m.shape == (H, W)
    expected = _depth_cm(k).astype(np.float64) / 100.0
    assert np.isnan(f.depth_m[0, 0]) and np.isnan(f.depth_m).sum() == 1
    np.testing.assert_allclose(f.depth_m[1:], expected[1:], rtol=1e-6, atol=0)
    assert f.depth_m[3, 4] == pytest.approx(655.35, abs=1e-4)
    assert f.flow_px.dtype == np.float32 and f.flow_px.shape == (H, W, 2)
    bad = np.zeros((H, W), bool)
    bad[1, 2] = bad[2, 3] = True
    assert np.isnan(f.flow_px[bad]).all() and not np.isnan(f.flow_px[~bad]).any()
    ok = ~bad
    ok[0, 1] = False
    np.testing.assert_array_equal(f.flow_px[ok][:, 0], k + 1.0)
    np.testing.assert_array_equal(f.flow_px[ok][:, 1], -1.5)
    np.testing.assert_allclose(f.flow_px[0, 1], (32767 / 8, -32767 / 8))
    assert f.dynamic_mask.dtype == bool and f.dynamic_mask[k].all() and f.dynamic_mask.sum() == W
    np.testing.assert_array_equal(f.K, _camera("cam0", 50.0).K)
    np.testing.assert_allclose(f.rect_R_cam, _camera("cam0", 50.0).rect_R_cam)


def test_cameras_are_kept_apart(gt: Path) -> None:
    """The same frame number in the event camera reads the event camera's own labels and intrinsics."""
    e = read_frame(gt, "event_camera_0", 110)
    c = read_frame(gt, "cam0", 110)
    assert e.dynamic_mask.all() and not c.dynamic_mask.all()
    assert e.K[0, 0] == 40.0 and c.K[0, 0] == 50.0
    assert e.flow_frame == 130 and e.depth_m[1, 0] == pytest.approx((5 * 7 + 600) / 100.0, abs=1e-5)


def test_read_frame_of_an_unlabelled_frame_names_the_nearest(gt: Path) -> None:
    """A frame without labels is an OctoError listing the nearest labelled frames."""
    with pytest.raises(OctoError, match=r"frame 112 .*\[110, 120, 100\]"):
        read_frame(gt, "cam0", 112)


def test_read_at_takes_the_nearest_labelled_frame_within_the_gap(gt: Path) -> None:
    """read_at(t) returns the frame nearest t (absolute int64 ns, no float rounding), none beyond max_gap_ns."""
    assert read_at(gt, "cam0", _t(110) + 4_000_000).frame == 110
    assert read_at(gt, "cam0", _t(110) + 60_000_000, max_gap_ns=50_000_000).frame == 120
    assert read_at(gt, "cam0", _t(110) + 50_000_000, max_gap_ns=50_000_000).frame == 110  # tie: the earlier
    assert read_at(gt, "cam0", _t(120) - 1).frame == 120
    assert read_at(gt, "cam0", _t(100) + 1).frame == 100
    with pytest.raises(OctoError, match="within 1000 ns"):
        read_at(gt, "cam0", _t(100) + 1001, max_gap_ns=1000)
    assert read_at(gt, "cam0", _t(100) + 1000, max_gap_ns=1000).frame == 100


def test_iter_frames_yields_every_frame_in_time_order(gt: Path) -> None:
    """iter_frames walks the chunks in order, decoding like read_frame."""
    frames = list(iter_frames(gt, "cam0"))
    assert [f.frame for f in frames] == list(FRAMES)
    for f in frames:
        one = read_frame(gt, "cam0", f.frame)
        np.testing.assert_array_equal(f.depth_m, one.depth_m)
        np.testing.assert_array_equal(f.flow_px, one.flow_px)


def test_incomplete_or_foreign_output_is_refused(gt: Path, tmp_path: Path) -> None:
    """No report without --truth (OctoError naming it); another stage's output and a missing one are ShardErrors."""
    with pytest.raises(OctoError, match=r"ground_truth_report\.json"):
        ground_truth_report(gt)
    other = tmp_path / "odometry"
    with ShardWriter(other, "odometry", {}) as writer:
        writer.write_npz("x", "y", a=np.zeros(1))
    with pytest.raises(ShardError):
        open_ground_truth(other)
    with pytest.raises(ShardError):
        cameras(tmp_path / "missing")
