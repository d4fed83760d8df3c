"""Scoring the labels of a simulated sequence against its truth (`stages.simulate.api`), as they are made.

Which frames: those with truth depth (the simulator renders it at the frames nearest each scan's end, every
camera); `max_eval_frames` > 0 keeps that many, evenly spread. Ours is scored at its own flow gap and at a gap
of one frame; the reference at its scan gap, against the truth flow between the frames it is paired with (the
error a user of its labels meets). Dynamic points: every scan that is labelled, per LiDAR point.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.camera_geometry import RectifiedCamera
from stages.decode import api as decoded_api
from stages.ground_truth.evaluate import DepthScore, DynamicScore, FlowScore
from stages.ground_truth.flow import ego_flow
from stages.ground_truth.scan_window import WorldScan
from stages.simulate import api as truth_api


@dataclass
class Scorer:
    """Accumulates every score of one run (see the module docstring)."""

    run: Any
    rgb: str
    frames: set[int]
    true_t_ns: dict[int, int]
    frame_id_of_scan: dict[int, int]
    depth: dict[str, DepthScore] = field(default_factory=dict)
    flow: dict[str, FlowScore] = field(default_factory=dict)
    dynamic: DynamicScore = field(default_factory=DynamicScore)

    @classmethod
    def open(cls, truth_dir: Path, decoded: Path, lidar: str, rgb: str, sample_frames: np.ndarray,
             max_frames: int) -> Scorer:
        """The scorer of a truth directory, for the sample frames that have truth."""
        run = truth_api.open_truth(truth_dir)
        have = np.intersect1d(truth_api.truth_depth_frames(run, rgb), sample_frames)
        if max_frames > 0 and have.size > max_frames:
            have = have[np.linspace(0, have.size - 1, max_frames).round().astype(int)]
        frames = truth_api.truth_table(run, f"{rgb}/frames", ["frame", "t_mid_ns"]).to_pydict()
        index = decoded_api.lidar_scan_index(decoded, lidar).to_pydict()
        return cls(run, rgb, {int(f) for f in have}, dict(zip(frames["frame"], frames["t_mid_ns"], strict=True)),
                   dict(zip(index["scan"], index["frame_id"], strict=True)))

    def wants(self, frame: int) -> bool:
        """Whether `frame` is scored."""
        return frame in self.frames

    def _world_T_rect(self, cam: RectifiedCamera, frame: int) -> np.ndarray:
        t = np.array([self.true_t_ns[frame]], np.int64)
        return np.asarray(truth_api.truth_body_poses(self.run, t)[0] @ cam.body_T_rect)

    def _truth_flow(self, cam: RectifiedCamera, truth_depth_m: np.ndarray, frame: int, frame2: int) -> np.ndarray:
        T = np.linalg.inv(self._world_T_rect(cam, frame2)) @ self._world_T_rect(cam, frame)
        return ego_flow(truth_depth_m, cam.K, T)

    def add(self, method: str, cam: RectifiedCamera, frame: int, depth_m: np.ndarray,
            flows: dict[str, tuple[np.ndarray, int]]) -> None:
        """Score one camera's labels of `frame`: depth_m (H,W) NaN = none; flows: name -> (flow (H,W,2) px, target
        frame) with the name the metric prefix (e.g. `flow_gap1`)."""
        truth = truth_api.read_truth_depth(self.run, cam.name, frame)
        self.depth.setdefault(f"{cam.name}/{method}", DepthScore()).add(depth_m, truth.depth_m, truth.dynamic_mask)
        for name, (flow, frame2) in flows.items():
            if frame2 not in self.true_t_ns:
                continue
            truth_flow = self._truth_flow(cam, truth.depth_m, frame, frame2)
            self.flow.setdefault(f"{cam.name}/{method}/{name}", FlowScore()).add(flow, truth_flow,
                                                                                 ~truth.dynamic_mask)

    def truth_labels(self, cam: RectifiedCamera, frame: int, frame2: int) -> tuple[np.ndarray, np.ndarray | None]:
        """Truth depth (H,W) m of `frame` and its truth flow (H,W,2) px to `frame2` (None: frame2 has no truth
        time), for the QA figures."""
        truth = truth_api.read_truth_depth(self.run, cam.name, frame)
        flow = self._truth_flow(cam, truth.depth_m, frame, frame2) if frame2 in self.true_t_ns else None
        return truth.depth_m, flow

    def add_scan(self, scan: WorldScan) -> None:
        """Score the dynamic labels of a scan's labelled points (those that reached some camera image)."""
        if scan.scan not in self.frame_id_of_scan or not scan.labelled.any():
            return
        truth = truth_api.truth_lidar_dynamic(self.run, self.frame_id_of_scan[scan.scan]).ravel()[scan.pixel]
        self.dynamic.add(scan.dynamic[scan.labelled], truth[scan.labelled])

    def report(self) -> dict[str, Any]:
        """{camera: {method: metrics}}, plus `dynamic_points`."""
        out: dict[str, Any] = {"dynamic_points": self.dynamic.summary()}
        for key, score in self.depth.items():
            cam, method = key.split("/")
            out.setdefault(cam, {}).setdefault(method, {}).update(score.summary())
        for key, fscore in self.flow.items():
            cam, method, name = key.split("/")
            out.setdefault(cam, {}).setdefault(method, {}).update(fscore.summary(name))
        return out
