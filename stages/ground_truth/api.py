"""Read API of the ground-truth output: the one module other stages (windows, probes, report) import.

    gt = "data/mini/ground_truth"
    cameras(gt)                               # ["cam0", "event_camera_0"]: the labelled cameras
    f = read_frame(gt, "cam0", frame=1234)    # by the left RGB frame index
    f = read_at(gt, "cam0", t_ns)             # the labelled frame nearest a main-clock time
    f.depth_m, f.flow_px, f.dynamic_mask      # (H,W) float32 m (NaN = none), (H,W,2) float32 px, (H,W) bool
    for f in iter_frames(gt, "cam0"): ...     # time order, one shard in memory at a time

Depth and flow are in the camera's rectified image (`f.K`, `f.rect_R_cam`: `pipeline.camera_geometry`), defined
at the frame's mid-exposure time `f.t_ns`; the flow points to frame `f.flow_frame` at `f.flow_t_ns` (forward,
static scene). Stored encodings (uint16 cm, int16 x 8) are decoded here (`encoding`).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.errors import OctoError
from pipeline.shards import ShardSet, open_shards
from stages.ground_truth.encoding import (
    DEPTH_SCALE_PER_M,
    FLOW_INVALID,
    FLOW_SCALE,
    decode_depth_m,
    decode_flow,
    encode_depth_cm,
    encode_flow,
)
from stages.ground_truth.layout import CHUNKS, FRAMES_TABLE, REPORT_FILE, STAGE_NAME

__all__ = ["DEPTH_SCALE_PER_M", "FLOW_INVALID", "FLOW_SCALE", "GroundTruthFrame", "cameras", "encode_depth_cm",
           "encode_flow", "frames_table", "ground_truth_report", "iter_frames", "open_ground_truth", "read_at",
           "read_frame"]

GroundTruth = str | Path | ShardSet


def open_ground_truth(gt: GroundTruth) -> ShardSet:
    """The ground-truth output at `gt` (ShardError when incomplete or written by another stage)."""
    return gt if isinstance(gt, ShardSet) else open_shards(gt, stage=STAGE_NAME)


def cameras(gt: GroundTruth) -> list[str]:
    """The labelled cameras, sorted."""
    return sorted(s.split("/")[0] for s in open_ground_truth(gt).streams if s.endswith(f"/{FRAMES_TABLE}"))


def frames_table(gt: GroundTruth, camera: str) -> pa.Table:
    """One row per labelled frame of `camera` (`layout.FRAMES`: frame, t_ns, flow_frame, flow_t_ns, chunk, index,
    coverage, n_scans, lidar_scan), in time order."""
    shards = open_ground_truth(gt)
    stream = f"{camera}/{FRAMES_TABLE}"
    if stream not in shards.streams:
        raise OctoError(f"{shards.directory}: camera {camera!r} was not labelled (labelled: {cameras(shards)})")
    return shards.read_table(stream)


@dataclass(frozen=True)
class GroundTruthFrame:
    """One labelled frame: depth_m (H,W) float32 (NaN = none); flow_px (H,W,2) float32 (NaN = none);
    dynamic_mask (H,W) bool (cleared as a moving object); K (3,3), rect_R_cam (3,3) of the rectified camera."""

    camera: str
    frame: int
    t_ns: int
    flow_frame: int
    flow_t_ns: int
    depth_m: np.ndarray
    flow_px: np.ndarray
    dynamic_mask: np.ndarray
    K: np.ndarray
    rect_R_cam: np.ndarray


def _frame(camera: str, d: dict[str, np.ndarray], i: int) -> GroundTruthFrame:
    return GroundTruthFrame(camera, int(d["frame"][i]), int(d["t_ns"][i]), int(d["flow_frame"][i]),
                            int(d["flow_t_ns"][i]), decode_depth_m(d["depth_cm"][i]), decode_flow(d["flow"][i]),
                            d["dynamic_mask"][i], d["K"], d["rect_R_cam"])


def read_frame(gt: GroundTruth, camera: str, frame: int) -> GroundTruthFrame:
    """The labels of left RGB frame `frame` in `camera`; OctoError naming the nearest labelled frames if absent."""
    shards = open_ground_truth(gt)
    table = frames_table(shards, camera).to_pydict()
    if frame not in table["frame"]:
        labelled = np.asarray(table["frame"])
        near = labelled[np.argsort(np.abs(labelled - frame))[:3]].tolist() if labelled.size else []
        raise OctoError(f"{shards.directory}: frame {frame} of {camera} has no labels (nearest labelled: {near})")
    row = table["frame"].index(frame)
    d = shards.npz(f"{camera}/{CHUNKS}", table["chunk"][row])
    return _frame(camera, d, int(table["index"][row]))


def read_at(gt: GroundTruth, camera: str, t_ns: int, max_gap_ns: int = 5_000_000) -> GroundTruthFrame:
    """The labelled frame of `camera` nearest main time `t_ns` (OctoError when none lies within max_gap_ns)."""
    shards = open_ground_truth(gt)
    table = frames_table(shards, camera)
    t = table.column("t_ns").to_numpy()
    if t.size == 0 or np.min(np.abs(t - t_ns)) > max_gap_ns:
        raise OctoError(f"{shards.directory}: no labelled {camera} frame within {max_gap_ns} ns of t_ns={t_ns}")
    return read_frame(shards, camera, int(table.column("frame")[int(np.argmin(np.abs(t - t_ns)))].as_py()))


def iter_frames(gt: GroundTruth, camera: str) -> Iterator[GroundTruthFrame]:
    """Every labelled frame of `camera` in time order, one shard in memory at a time."""
    shards = open_ground_truth(gt)
    for name in shards.streams[f"{camera}/{CHUNKS}"]["files"]:
        d = shards.npz(f"{camera}/{CHUNKS}", name.removesuffix(".npz"))
        for i in range(d["frame"].size):
            yield _frame(camera, d, i)


def ground_truth_report(gt: GroundTruth) -> dict[str, Any]:
    """`ground_truth_report.json` (sequences with truth): per camera and method the metrics, dynamic points."""
    shards = open_ground_truth(gt)
    path = shards.directory / REPORT_FILE
    if not path.is_file():
        raise OctoError(f"{shards.directory}: no {REPORT_FILE} (written only when the stage had --truth)")
    return dict(json.loads(path.read_text()))
