"""Read API of the simulate stage's truth: the one module other stages import from `stages.simulate`.

A simulated run is the simulate output directory (`raw/`: `bag/`, `rig/`, `truth/`, `_manifest.json`);
`truth/README.md` in it describes every truth table. Times are int64 ns: `t_ns` on the main clock,
`t_dev_ns` on a device's own clock.

- `open_truth(path)`: the run (its manifest checked), from the run directory or its `truth/` directory;
- `truth_table(run, name, columns)`: a truth table (`trajectory`, `imu`, `cam0/frames`, `clocks/imu`, ...);
- `recording_span_ns(run)`: [start, end) main ns of the recording;
- `truth_clock(run, clock)`: a device clock's exact map (`KnotClock`: `to_main`, `to_device`) for the clock
  names of `truth/clocks/` (the rig's sensor names and `host`; `lidar` is the Ouster's free-running oscillator);
- `ouster_timestamp_clock(run)`: the Ouster's pulse-locked timestamp clock (what it reports after the lock:
  `to_main`, `to_device`, `lock_t_ns`), rebuilt from its oscillator and `truth/clocks/lidar_locked.json`
  (ValueError when the Ouster never locked, fault `lidar_sync_unplugged`); before the lock its timestamps are the
  oscillator's, so `truth_clock(run, "lidar").to_main(t_dev_ns)` is the true main time of a pre-lock column
  (within 1 ns; the column's own time is also in `truth/lidar/scans`, `column_t_ns`);
- `truth_depth_frames(run, camera)`: the sorted int64 frame keys with depth/flow truth for `camera` (an RGB or an
  event camera); the keys are the left RGB camera's frame indices, the frame nearest each LiDAR scan's end, and
  every camera has the same ones (empty for a run without depth truth);
- `read_truth_depth(run, camera, frame)`: that camera's depth/flow truth at a key (`TruthDepth`: depth, flow,
  dynamic mask, pose, K and rotation of the camera's rectified camera, times);
- `truth_body_poses(run, t_ns)`: the true world_T_body at main times (interpolated from `truth/trajectory`);
- `truth_lidar_dynamic(run, frame_id)`: (H,W) bool, the LiDAR pixels of scan `frame_id` that hit a moving
  object (staggered, as the sensor reports; `truth/lidar/scans`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from pipeline.shards import MANIFEST_NAME, ShardSet, open_shards
from stages.simulate.clocks import KnotClock, PulseLockedClock

TRUTH = "truth"
OUSTER_OSCILLATOR = "lidar"


def depth_flow_stream(camera: str) -> str:
    """The truth stream of camera `camera`'s depth/flow NPZ shards (`truth/<camera>/depth_flow`)."""
    return f"{TRUTH}/{camera}/depth_flow"


def frame_shard_name(frame: int) -> str:
    """The depth/flow NPZ shard name (without `.npz`) of key `frame` (the left RGB frame index)."""
    return f"frame_{int(frame):06d}"


def open_truth(path: str | Path) -> ShardSet:
    """The simulated run at `path` (the simulate output, or its `truth/` directory); ShardError if incomplete."""
    path = Path(path)
    if path.name == TRUTH and not (path / MANIFEST_NAME).is_file() and (path.parent / MANIFEST_NAME).is_file():
        path = path.parent
    return open_shards(path, stage="simulate")


def truth_table(run: ShardSet, name: str, columns: list[str] | None = None) -> pa.Table:
    """Truth table `truth/<name>` (see truth/README.md for names and columns)."""
    return run.read_table(f"{TRUTH}/{name}", columns)


def truth_clocks(run: ShardSet) -> list[str]:
    """Names of the device clocks with a truth map (`truth/clocks/<name>`)."""
    prefix = f"{TRUTH}/clocks/"
    return sorted(s[len(prefix):] for s, r in run.streams.items() if s.startswith(prefix) and r["kind"] == "parquet")


def truth_clock(run: ShardSet, clock: str) -> KnotClock:
    """The exact map of device clock `clock` (int64 ns both ways, piecewise linear through its knots)."""
    knots = truth_table(run, f"clocks/{clock}", ["t_dev_ns", "t_ns"])
    return KnotClock(knots.column("t_dev_ns").to_numpy(), knots.column("t_ns").to_numpy())


def ouster_timestamp_clock(run: ShardSet) -> PulseLockedClock:
    """The Ouster's timestamp clock in SYNC_PULSE_IN mode (valid from `lock_t_ns` on; before it, the oscillator)."""
    lock = json.loads(run.file(f"{TRUTH}/clocks", "lidar_locked.json").read_text())
    if not lock["pulse_detect_t_ns"]:
        raise ValueError(f"{run.directory}: the Ouster never locked to a sync pulse (fault lidar_sync_unplugged); "
                         f"its timestamps are the free-running oscillator's: use truth_clock(run, "
                         f"{OUSTER_OSCILLATOR!r})")
    return PulseLockedClock(truth_clock(run, OUSTER_OSCILLATOR), np.asarray(lock["pulse_detect_t_ns"], np.int64),
                            np.asarray(lock["pulse_second"], np.int64))


def recording_span_ns(run: ShardSet) -> tuple[int, int]:
    """[start, end) main int64 ns of the recording (the simulate manifest's `bag` info)."""
    info = run.streams["bag"]["info"]
    return int(info["t_start_ns"]), int(info["t_end_ns"])


@dataclass(frozen=True)
class TruthDepth:
    """Depth/flow truth of one camera at one depth-truth frame, in the camera's rectified camera.

    depth_m: (H, W) float32 z-depth (m; inf = no surface); flow_px: (H, W, 2) float32 forward flow (du, dv) in
    px to `t_next_ns` in the same rectified camera then (NaN where the point is behind it); dynamic_mask: (H, W)
    bool (a moving vehicle); world_T_rect: (4, 4) float64 pose of the rectified camera at `t_ns` (x right, y down,
    z forward); K: (3, 3) float64 rectified intrinsics (px); rect_R_cam: (3, 3) float64 rotation camera optical
    frame -> rectified frame; t_ns, t_next_ns: main ns (the left RGB frame's and the next one's mid-exposure);
    frame: the key (the left RGB camera's frame index).
    """

    depth_m: np.ndarray
    flow_px: np.ndarray
    dynamic_mask: np.ndarray
    world_T_rect: np.ndarray
    K: np.ndarray
    rect_R_cam: np.ndarray
    t_ns: int
    t_next_ns: int
    frame: int


def truth_depth_frames(run: ShardSet, camera: str) -> np.ndarray:
    """Sorted (N,) int64 frame keys with depth/flow truth for `camera` (empty when it has none)."""
    rec = run.streams.get(depth_flow_stream(camera))
    if rec is None or rec["kind"] != "npz":
        return np.empty(0, dtype=np.int64)
    keys = [int(f[len("frame_"):-len(".npz")]) for f in rec["files"] if f.startswith("frame_") and f.endswith(".npz")]
    return np.sort(np.asarray(keys, dtype=np.int64))


def read_truth_depth(run: ShardSet, camera: str, frame: int) -> TruthDepth:
    """The depth/flow truth of `camera` at key `frame`; ValueError naming the keys there are when it has none."""
    keys = truth_depth_frames(run, camera)
    if keys.size == 0:
        cams = sorted(s.split("/")[1] for s, r in run.streams.items()
                      if s.startswith(f"{TRUTH}/") and s.endswith("/depth_flow") and r["kind"] == "npz")
        raise ValueError(f"{run.directory}: camera {camera!r} has no depth/flow truth (cameras with it: {cams})")
    if int(frame) not in set(keys.tolist()):
        j = int(np.clip(np.searchsorted(keys, frame), 1, keys.size - 1)) if keys.size > 1 else 0
        near = keys[max(j - 1, 0):j + 1].tolist()
        raise ValueError(f"{run.directory}: camera {camera!r} has no depth/flow truth at frame {frame}; its "
                         f"{keys.size} keys span {int(keys[0])}..{int(keys[-1])} (nearest: {near}); "
                         "use truth_depth_frames(run, camera)")
    d = run.npz(depth_flow_stream(camera), frame_shard_name(frame))
    return TruthDepth(depth_m=d["depth_m"], flow_px=d["flow_px"], dynamic_mask=d["dynamic_mask"],
                      world_T_rect=d["world_T_rect"], K=d["K"], rect_R_cam=d["rect_R_cam"], t_ns=int(d["t_ns"]),
                      t_next_ns=int(d["t_next_ns"]), frame=int(d["frame"]))


def truth_lidar_dynamic(run: ShardSet, frame_id: int) -> np.ndarray:
    """(H,W) bool: the pixels of LiDAR scan `frame_id` (the Ouster frame id) on moving objects, staggered."""
    return np.asarray(run.npz(f"{TRUTH}/lidar/scans", f"scan_{int(frame_id):06d}")["dynamic_mask"], bool)


_POSE_COLUMNS = [f"world_T_body_{r}{c}" for r in range(3) for c in range(4)]


def truth_body_poses(run: ShardSet, t_ns: np.ndarray | int) -> np.ndarray:
    """(M, 4, 4) float64 true world_T_body at main times `t_ns` (M = its size), from the 1 kHz `truth/trajectory`:
    the row itself at a knot, else linear in translation and slerp in rotation between the two knots around it.

    ValueError naming the trajectory's span when a time lies outside it.
    """
    from scipy.spatial.transform import Rotation  # here: the other readers do not pay for the import

    t = np.atleast_1d(np.asarray(t_ns, dtype=np.int64)).ravel()
    table = truth_table(run, "trajectory", ["t_ns", *_POSE_COLUMNS])
    knots = table.column("t_ns").to_numpy()
    rows = np.stack([table.column(c).to_numpy() for c in _POSE_COLUMNS], axis=1).reshape(-1, 3, 4)
    if t.size and (t.min() < knots[0] or t.max() > knots[-1]):
        bad = int(t[(t < knots[0]) | (t > knots[-1])][0])
        raise ValueError(f"{run.directory}: truth_body_poses: t_ns {bad} is outside the truth trajectory's span "
                         f"[{int(knots[0])}, {int(knots[-1])}] ns")
    j = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, knots.size - 2)
    alpha = (t - knots[j]).astype(np.float64) / (knots[j + 1] - knots[j]).astype(np.float64)
    r0, r1 = rows[j, :, :3], rows[j + 1, :, :3]
    step = Rotation.from_matrix(np.swapaxes(r0, 1, 2) @ r1).as_rotvec()
    out = np.zeros((t.size, 4, 4))
    out[:, :3, :3] = r0 @ Rotation.from_rotvec(alpha[:, None] * step).as_matrix()
    out[:, :3, 3] = rows[j, :, 3] + alpha[:, None] * (rows[j + 1, :, 3] - rows[j, :, 3])
    out[:, 3, 3] = 1.0
    at_knot = np.flatnonzero(knots[j] == t)
    out[at_knot, :3, :] = rows[j[at_knot]]
    last = np.flatnonzero(t == knots[-1])
    out[last, :3, :] = rows[-1]
    return out
