"""Names and schemas of the ground-truth output directory (shared by the stage and its read API).

Per labelled camera `<camera>` (the left RGB camera, and each event camera), in its rectified image:
- `<camera>/chunks/chunk_NNNNN.npz` (compressed, up to `frames_per_chunk` frames each): `depth_cm` (K,H,W)
  uint16 (0 = none, `encoding`), `flow` (K,H,W,2) int16 x FLOW_SCALE (FLOW_INVALID = none), `dynamic_mask`
  (K,H,W) bool (pixels cleared as dynamic), `frame` (K,) int64 (the left RGB frame index), `t_ns` (K,) int64
  (the frame's mid-exposure main time: depth and flow are defined there), `flow_frame`, `flow_t_ns` (K,) the
  later frame the flow points to; scalars `flow_gap_frames`, `flow_scale`, `flow_invalid`, `depth_scale_per_m`;
  `K` (3,3) and `rect_R_cam` (3,3) of the rectified camera;
- `<camera>/frames/` (FRAMES): one row per labelled frame: frame, t_ns, flow_frame, flow_t_ns, chunk (file stem),
  index (in the chunk), coverage (share of pixels with depth), n_scans (scans accumulated), lidar_scan (the
  nearest scan's decode number);
- `ground_truth_report.json` (with truth): per camera and method the depth/flow metrics, dynamic-point rates;
  `qa/*.png`: overlays and error maps.
"""

from __future__ import annotations

import pyarrow as pa

STAGE_NAME = "ground_truth"
CHUNKS = "chunks"
FRAMES_TABLE = "frames"
QA_STREAM = "qa"
REPORT_FILE = "ground_truth_report.json"

FRAMES = pa.schema([("frame", pa.int64()), ("t_ns", pa.int64()), ("flow_frame", pa.int64()),
                    ("flow_t_ns", pa.int64()), ("chunk", pa.string()), ("index", pa.int32()),
                    ("coverage", pa.float64()), ("n_scans", pa.int32()), ("lidar_scan", pa.int64())])


def chunk_name(chunk: int) -> str:
    """File stem of shard number `chunk`."""
    return f"chunk_{chunk:05d}"
