"""Writes one camera's labelled frames as chunked, compressed NPZ shards plus the frames table (`layout`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.camera_geometry import RectifiedCamera
from pipeline.shards import ShardWriter
from stages.ground_truth.encoding import DEPTH_SCALE_PER_M, FLOW_INVALID, FLOW_SCALE
from stages.ground_truth.layout import CHUNKS, FRAMES, FRAMES_TABLE, chunk_name


@dataclass
class CameraShards:
    """Buffers frames of camera `cam` and writes `frames_per_chunk` of them per NPZ shard."""

    writer: ShardWriter
    cam: RectifiedCamera
    frames_per_chunk: int
    flow_gap_frames: int
    _buf: dict[str, list[np.ndarray]] = field(default_factory=dict)
    _rows: list[dict[str, object]] = field(default_factory=list)
    _chunk: int = 0
    written: int = 0

    def add(self, depth_cm: np.ndarray, flow_i16: np.ndarray, dyn_mask: np.ndarray, frame: int, t_ns: int,
            flow_frame: int, flow_t_ns: int, n_scans: int, lidar_scan: int) -> None:
        """One labelled frame (already encoded, `encoding`)."""
        for key, value in (("depth_cm", depth_cm), ("flow", flow_i16), ("dynamic_mask", dyn_mask),
                           ("frame", np.int64(frame)), ("t_ns", np.int64(t_ns)),
                           ("flow_frame", np.int64(flow_frame)), ("flow_t_ns", np.int64(flow_t_ns))):
            self._buf.setdefault(key, []).append(np.asarray(value))
        self._rows.append({"frame": frame, "t_ns": t_ns, "flow_frame": flow_frame, "flow_t_ns": flow_t_ns,
                           "chunk": chunk_name(self._chunk), "index": len(self._buf["frame"]) - 1,
                           "coverage": float((depth_cm > 0).mean()), "n_scans": n_scans, "lidar_scan": lidar_scan})
        if len(self._buf["frame"]) >= self.frames_per_chunk:
            self.flush()

    def flush(self) -> None:
        """Write the buffered frames (if any) as the next shard and their frames-table rows."""
        if not self._buf.get("frame"):
            return
        arrays = {k: np.stack(v) for k, v in self._buf.items()}
        self.writer.write_npz(f"{self.cam.name}/{CHUNKS}", chunk_name(self._chunk), compressed=True, **arrays,
                              flow_gap_frames=np.int64(self.flow_gap_frames), flow_scale=np.float64(FLOW_SCALE),
                              flow_invalid=np.int64(FLOW_INVALID), depth_scale_per_m=np.float64(DEPTH_SCALE_PER_M),
                              K=self.cam.K, rect_R_cam=self.cam.rect_R_cam)
        table = self.writer.table(f"{self.cam.name}/{FRAMES_TABLE}", FRAMES)
        table.append({name: [r[name] for r in self._rows] for name in FRAMES.names})
        self.written += len(self._rows)
        self._buf, self._rows = {}, []
        self._chunk += 1
