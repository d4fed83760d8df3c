"""`rgb_left_rect_depth.h5` and `flow.h5` of the released layout (REFERENCE_PIPELINE sections 4.6, 4.7) from our
ground truth of the left RGB camera, one labelled frame at a time (bounded memory).

`rgb_left_rect_depth.h5`: `depth_cm` (N, H, W) uint16 (0 = none; chunks (1, H, W), Blosc2 zstd 5 bit-shuffle),
`K_rect` (3, 3) and `R3` (3, 3, rect_R_cam) of the rectified camera, `imgl_T_ouster` (4, 4), `raw_res` int32
[W, H], `poses` (N, 4, 4) float32 map_T_lidar at each label's time (our trajectory), `timestamps` (N,) f64 s,
`lidar_indices` (N,) int64 rows of `ouster/t`, `left_img_indices` (N,) int64 video frames of `img_left.mp4`;
attrs `depth_scale_cm` = 100, `n_scans` = N. `flow.h5`: `flow_uv` (N, 2, H, W) int16 (1/8 px, -32768 invalid,
fill value too), attrs `flow_gap`, `flow_scale`, `flow_invalid`, `n_scans`.

The same two files for each event camera are ours, `ev_<side>_rect_depth.h5` and `ev_<side>_flow.h5` (the
reference labels only the left RGB camera), with `ev<l|r>_T_ouster` in place of `imgl_T_ouster`.

Where ours differs (attrs say so): a label is defined at its RGB frame's mid-exposure time (the reference's at the
LiDAR scan time, with the frame up to 5 ms away uncompensated), so `timestamps` are frame times; N counts the
labelled frames (one per scan that has a left frame within 50 ms), not every scan; the flow goes to the frame
`flow_gap_s` later and also moves dynamic objects out (static-scene flow, as the reference's).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import h5py
import hdf5plugin
import numpy as np

from stages.ground_truth import api as gt_api


def _blosc() -> dict[str, object]:
    return dict(hdf5plugin.Blosc2(cname="zstd", clevel=5, filters=hdf5plugin.Blosc2.BITSHUFFLE))


def write_depth_and_flow(depth_path: Path, flow_path: Path, ground_truth: Path, camera: str, cam_T_ouster: np.ndarray,
                         scan_rows: dict[int, int], map_T_lidar_at: Callable[[np.ndarray], np.ndarray],
                         raw_res: tuple[int, int], scan_period_s: float, extrinsic_name: str = "imgl_T_ouster") -> int:
    """Both files for `camera` (module docstring), in one pass over its labels; `cam_T_ouster` (4, 4) is stored as
    `extrinsic_name`; `scan_rows` maps a decode scan number to its row of `ouster/t`; `map_T_lidar_at(t_ns (N,))
    -> (N, 4, 4)` the LiDAR's pose; `scan_period_s` the LiDAR's (the reference counts `flow_gap` in scans).
    Returns the label count (no file is written without labels)."""
    frames = gt_api.frames_table(ground_truth, camera)
    n = frames.num_rows
    if n == 0:
        return 0
    t_ns, gap_s = np.zeros(n, np.int64), np.zeros(n)
    with h5py.File(depth_path, "w") as dfile, h5py.File(flow_path, "w") as ffile:
        for i, f in enumerate(gt_api.iter_frames(ground_truth, camera)):
            if i == 0:
                h, w = f.depth_m.shape
                depth = dfile.create_dataset("depth_cm", (n, h, w), np.uint16, chunks=(1, h, w), **_blosc())
                flow = ffile.create_dataset("flow_uv", (n, 2, h, w), np.int16, chunks=(1, 2, h, w),
                                            fillvalue=gt_api.FLOW_INVALID, **_blosc())
                dfile["K_rect"], dfile["R3"] = f.K, f.rect_R_cam
            depth[i] = gt_api.encode_depth_cm(f.depth_m)
            flow[i] = gt_api.encode_flow(f.flow_px).transpose(2, 0, 1)
            t_ns[i], gap_s[i] = f.t_ns, (f.flow_t_ns - f.t_ns) / 1e9
        dfile[extrinsic_name] = cam_T_ouster
        dfile["raw_res"] = np.array(raw_res, np.int32)
        dfile.create_dataset("poses", data=np.asarray(map_T_lidar_at(t_ns), np.float32), **_blosc())
        dfile["timestamps"] = t_ns / 1e9
        dfile["lidar_indices"] = np.array([scan_rows[int(s)] for s in frames.column("lidar_scan").to_numpy()],
                                          np.int64)
        dfile["left_img_indices"] = frames.column("frame").to_numpy().astype(np.int64)
        dfile.attrs.update({"depth_scale_cm": gt_api.DEPTH_SCALE_PER_M, "n_scans": n, "octo_note":
                            "labels at the RGB frame's mid-exposure time (timestamps are frame times); one per "
                            "scan with a left frame within 50 ms; poses from octo odometry"})
        gap = float(np.median(gap_s))
        ffile.attrs.update({"flow_gap": round(gap / scan_period_s), "flow_scale": gt_api.FLOW_SCALE,
                            "flow_invalid": gt_api.FLOW_INVALID, "n_scans": n, "octo_flow_gap_s": gap,
                            "octo_note": "forward static-scene flow to the frame flow_gap_s later, 1/8 px; flow_gap "
                                         "in LiDAR scans as the reference counts it"})
    return n
