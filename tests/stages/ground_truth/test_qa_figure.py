"""The ground-truth QA figures: rectification of the underlay, files written and registered, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.camera_geometry import RectifiedCamera, intrinsics, undistort_normalized
from pipeline.shards import ShardWriter, open_shards
from schemas.rig import CameraModel
from stages.ground_truth.qa_figure import FigureFrame, rectify_image, write_figures

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _rotation_y(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])


def _camera(name: str, w: int = 40, h: int = 30) -> RectifiedCamera:
    model = CameraModel(width=w, height=h, fx=30.0, fy=31.0, cx=(w - 1) / 2, cy=(h - 1) / 2,
                        distortion=(-0.12, 0.02, 0.001, -0.002, 0.0))
    K = intrinsics(model)
    K[0, 0] = K[1, 1] = 28.0
    return RectifiedCamera(name, model, K, _rotation_y(2.0), np.eye(4), "stereo")


def _frame(cam: RectifiedCamera, frame: int, truth: bool) -> FigureFrame:
    rng = np.random.default_rng(frame)
    h, w = cam.height, cam.width
    depth = np.where(rng.random((h, w)) < 0.6, rng.uniform(2.0, 40.0, (h, w)), np.nan).astype(np.float32)
    flow = np.where(np.isfinite(depth)[..., None], rng.normal(0.0, 3.0, (h, w, 2)), np.nan).astype(np.float32)
    if not truth:
        return FigureFrame(cam, frame, frame * 10_000_000, depth, flow)
    truth_depth = np.where(np.isfinite(depth), depth * 1.01, np.inf).astype(np.float32)
    ref = np.where(rng.random((h, w)) < 0.5, truth_depth * 0.97, np.nan).astype(np.float32)
    return FigureFrame(cam, frame, frame * 10_000_000, depth, flow, ref, truth_depth, flow + np.float32(0.5))


def _decoded_without_video(tmp_path: Path) -> Path:
    with ShardWriter(tmp_path / "decoded", "decode", {}) as w:
        w.set_info("lidar", type="ouster_lidar")
    return tmp_path / "decoded"


def _write(out: Path, frames: list[FigureFrame], decoded: Path, rgb: str) -> dict[str, str]:
    with ShardWriter(out, "ground_truth", {}) as writer:
        writer.qa["figures"] = write_figures(writer, "qa", frames, decoded, rgb)
    return writer.qa["figures"]


def test_rectify_image_inverts_the_lens() -> None:
    """Sampling an image whose values are its own raw x (y) coordinate gives, at each rectified pixel, the raw
    position its ray hits; undistorting that position and rotating it back must land on the rectified pixel."""
    cam = _camera("cam0")
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    raw_x, raw_y = rectify_image(u, cam), rectify_image(v, cam)
    ok = np.isfinite(raw_x) & np.isfinite(raw_y)
    assert ok.mean() > 0.8
    m = cam.model
    x, y, conv = undistort_normalized((raw_x[ok] - m.cx) / m.fx, (raw_y[ok] - m.cy) / m.fy, m.distortion)
    assert conv.all()
    rect = np.stack([x, y, np.ones_like(x)], axis=-1) @ cam.rect_R_cam.T @ cam.K.T
    np.testing.assert_allclose(rect[:, 0] / rect[:, 2], u[ok], atol=1e-3)
    np.testing.assert_allclose(rect[:, 1] / rect[:, 2], v[ok], atol=1e-3)


def test_figures_written_and_registered(tmp_path: Path) -> None:
    rgb, events = _camera("cam0"), _camera("event_camera_0", 32, 24)
    frames = [_frame(rgb, 7, truth=True), _frame(events, 7, truth=False),
              FigureFrame(events, 9, 90_000_000, np.full((24, 32), np.nan, np.float32),
                          np.full((24, 32, 2), np.nan, np.float32))]
    decoded = _decoded_without_video(tmp_path)
    figures = _write(tmp_path / "gt", frames, decoded, "cam0")
    assert list(figures.values()) == ["qa/cam0_frame000007.png", "qa/event_camera_0_frame000007.png",
                                      "qa/event_camera_0_frame000009.png"]
    assert "errors vs truth" in next(iter(figures))
    shards = open_shards(tmp_path / "gt", "ground_truth")
    assert shards.manifest["qa"]["figures"] == figures
    assert shards.streams["qa"]["files"] == [p.removeprefix("qa/") for p in figures.values()]
    for rel in figures.values():
        assert (tmp_path / "gt" / rel).read_bytes()[:8] == PNG_MAGIC
    # without the RGB video the figures have no underlay, and the manifest says why
    assert any("cam0" in w and "without" in w for w in shards.manifest["warnings"])
    again = _write(tmp_path / "gt2", frames, decoded, "cam0")
    for rel in again.values():
        assert (tmp_path / "gt" / rel).read_bytes() == (tmp_path / "gt2" / rel).read_bytes()


def test_figure_over_the_mini_video(mini_run: Path, mini_decoded: Path, tmp_path: Path) -> None:
    from pipeline.camera_geometry import rectified_cameras
    from pipeline.rig_bundle import load_rig
    from stages.decode.api import DecodedVideo

    rig = load_rig(mini_run / "rig").rig
    cam = rectified_cameras(rig, "rig.yaml", "flir_camera", ["cam0"], "auto", "test")["cam0"]
    with DecodedVideo(mini_decoded, "cam0", "gray") as video:
        raw = video.frame(3)
    rect = rectify_image(raw, cam)
    assert rect.shape == (cam.height, cam.width) and np.isfinite(rect).mean() > 0.9
    h, w = cam.height, cam.width
    depth = np.full((h, w), 10.0, np.float32)
    depth[: h // 2] = np.nan
    frames = [FigureFrame(cam, 3, 30_000_000, depth, np.zeros((h, w, 2), np.float32))]
    figures = _write(tmp_path / "gt", frames, mini_decoded, "cam0")
    manifest = json.loads((tmp_path / "gt" / "_manifest.json").read_text())
    assert manifest["warnings"] == []
    assert (tmp_path / "gt" / figures["ground truth: cam0 frame 3: depth, flow"]).stat().st_size > 1000
