"""`octo windows` (`run`): one sequence's stage outputs -> the model's training samples, 1.4 s windows.

Inputs (`stages.windows.STAGE`): `odometry` (scan reference times, deskewed scans, the trajectory), `synced`
(left RGB frame mid-exposure times, the IMU and CAN on the main clock), `decoded` (the RGB video), `events`
(filter-bank readouts), `ground_truth` (which frames have depth/flow labels: referenced by frame number, not
copied), `rig` (sensor choice, calibrations, body_T_sensor).

Per window (`plan`): 8 scans 0.2 s apart, the left RGB frame nearest each (its mid-exposure time is the slot
time), the event readout nearest that time, the IMU over 1.6 s centred on the window; then (`images`) the RGB
frames rectified and cut to 192 x 192, the event frames likewise, the deskewed range images destaggered and
cropped to the forward 90 degrees; the IMU linearly interpolated onto a uniform 400 Hz grid and rotated into the
body frame (the rig's mounting is then no longer in the data: accelerometer then gyroscope, `IMU_CHANNELS`); the
ego-motion targets at the slot times (relative poses, body velocities, speed from the trajectory; steering from
CAN). Windows are written in time order, `windows_per_shard` per shard directory; a shard is built from
per-frame caches, so memory stays at one shard plus the frames the next windows share.

Bad input policy: a missing sensor, a recording without the RGB video, or no window at all is an `OctoError`
naming the fix; candidates that cannot be used are counted per reason (`plan.REJECT_REASONS`, manifest
`streams.windows.counts`); no CAN steering gives NaN targets and a warning.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.camera_geometry import rectified_cameras
from pipeline.config import to_jsonable
from pipeline.errors import ConfigError, OctoError
from pipeline.progress import progress
from pipeline.rig_bundle import body_T_sensor, load_rig, pick_sensor
from pipeline.shards import ShardWriter
from pipeline.stage_contract import StageInputs
from schemas.rig import Rig
from stages.clock_sync import api as synced_api
from stages.decode.api import DecodedVideo
from stages.events.api import EventFrames
from stages.ground_truth import api as gt_api
from stages.odometry import api as odometry_api
from stages.windows.images import ForwardCrop, SquareSampler, destagger
from stages.windows.layout import (
    ARRAYS,
    GEOMETRY_STREAM,
    IMU_CHANNELS,
    QA_STREAM,
    SAMPLES_STREAM,
    STAGE_NAME,
    WINDOWS_SCHEMA,
    WINDOWS_TABLE,
    shard_dir,
)
from stages.windows.params import SPLITS, WindowsParams, check_params
from stages.windows.plan import PlanInputs, PlanRules, WindowPlan, imu_grid_ns, plan_windows, step_in_scans
from stages.windows.qa_figure import write_window_figure

CACHE_FRAMES = 64


@dataclass(frozen=True)
class Sensors:
    """The rig sensors a window is made of (names in the rig and in the stage outputs)."""

    lidar: str
    rgb: str
    events: str
    imu: str
    can: str | None


def pick_sensors(p: WindowsParams, rig: Rig) -> Sensors:
    """Each sensor by its params key, else the rig's left / only one (errors name the key)."""
    has_can = any(s.kind == "can" for s in rig.sensors.values())
    return Sensors(
        lidar=pick_sensor(rig, "ouster_lidar", p.lidar, "windows.lidar"),
        rgb=pick_sensor(rig, "flir_camera", p.rgb_camera, "windows.rgb_camera", "left"),
        events=pick_sensor(rig, "event_camera", p.event_camera, "windows.event_camera", "left"),
        imu=pick_sensor(rig, "vectornav_imu", p.imu, "windows.imu"),
        can=pick_sensor(rig, "can", p.can, "windows.can") if p.can or has_can else None,
    )


class Caches:
    """Per-frame inputs made once and kept for the windows that share them (at most CACHE_FRAMES each)."""

    def __init__(self, make: dict[str, Callable[[int], np.ndarray]]) -> None:
        self.make = make
        self.kept: dict[str, OrderedDict[int, np.ndarray]] = {k: OrderedDict() for k in make}

    def get(self, kind: str, key: int) -> np.ndarray:
        """The `kind` input of frame/scan/readout `key`, made on first use."""
        kept = self.kept[kind]
        if key not in kept:
            kept[key] = self.make[kind](key)
            if len(kept) > CACHE_FRAMES:
                kept.popitem(last=False)
        kept.move_to_end(key)
        return kept[key]


class WindowSources:
    """Everything opened from the inputs, and how one frame of each sensor becomes a model input."""

    def __init__(self, p: WindowsParams, inputs: StageInputs) -> None:
        missing = [k for k in ("odometry", "synced", "decoded", "events", "rig") if inputs.get(k) is None]
        if missing:
            raise ConfigError(f"octo windows: missing inputs {missing}")
        self.p = p
        self.paths = {k: Path(v) for k, v in inputs.items() if v is not None}
        rig_dir = self.paths["rig"]
        self.rig = load_rig(rig_dir).rig
        self.sensors = pick_sensors(p, self.rig)
        need = "the windows stage rectifies its frames"
        self.rgb_cam = rectified_cameras(self.rig, str(rig_dir / "rig.yaml"), "flir_camera", [self.sensors.rgb],
                                         "auto", need)[self.sensors.rgb]
        synced = self.paths["synced"]
        tables = synced_api.synced_tables(synced)
        if f"{self.sensors.rgb}/frames" not in tables:
            raise OctoError(f"{synced}: no {self.sensors.rgb}/frames table: the recording has no RGB video (e.g. "
                            "`octo simulate --no-camera-pixels`); windows need the camera's pixels")
        frames = synced_api.read_synced_table(synced, f"{self.sensors.rgb}/frames", ["frame", "t_ns"])
        order = np.argsort(frames.column("t_ns").to_numpy(), kind="stable")
        self.rgb_frame = frames.column("frame").to_numpy().astype(np.int64)[order]
        self.rgb_t_ns = frames.column("t_ns").to_numpy().astype(np.int64)[order]
        self.bank = EventFrames(self.paths["events"], self.sensors.events)
        self.traj = odometry_api.trajectory(self.paths["odometry"])
        self.scans = odometry_api.DeskewedScans(self.paths["odometry"])
        index = odometry_api.scan_index(self.paths["odometry"])
        self.scan_ids = index.column("scan").to_numpy().astype(np.int64)
        self.scan_t_ns = index.column("t_ns").to_numpy().astype(np.int64)
        if self.scan_ids.size < p.frames:
            raise OctoError(f"{self.paths['odometry']}: {self.scan_ids.size} deskewed scans, fewer than one "
                            f"window's {p.frames}; rerun odometry (write_scans: true) on a longer recording")
        self.imu_t_ns, self.imu_body = self._imu(synced, tables)
        self.steer_t_ns, self.steer_deg = self._steering(synced, tables)
        self.gt_frames: set[int] = set()  # labelled RGB frames; none without a ground_truth input (`stages.embed`)
        if "ground_truth" in self.paths:
            labelled = gt_api.frames_table(self.paths["ground_truth"], self.sensors.rgb).column("frame").to_numpy()
            self.gt_frames = set(labelled.astype(np.int64).tolist())
        body_T_lidar = body_T_sensor(self.rig, self.sensors.lidar)
        self.lidar_origin_body_m = body_T_lidar[:3, 3]
        self.square_rgb = SquareSampler.for_grid(self.rgb_cam.height, self.rgb_cam.width, p.image_px,
                                                 self.rgb_cam.K, to_source=self.rgb_cam)
        h, w = self.bank.frame(0).shape[1:]
        self.square_events = SquareSampler.for_grid(h, w, p.image_px, self.bank.K)
        self.crop, self.pixel_shift = self._forward_crop()
        self.video = DecodedVideo(self.paths["decoded"], self.sensors.rgb, "rgb24")
        self.caches = Caches({"rgb": self._rgb, "events": self._events, "lidar": self._lidar})

    def _imu(self, synced: Path, tables: list[str]) -> tuple[np.ndarray, np.ndarray]:
        stream = f"{self.sensors.imu}/imu"
        if stream not in tables:
            raise OctoError(f"{synced}: no synced IMU table {stream}; check clock_sync's report for the IMU")
        cols = ["t_ns", "accel_x_mps2", "accel_y_mps2", "accel_z_mps2", "gyro_x_radps", "gyro_y_radps",
                "gyro_z_radps"]
        t = synced_api.read_synced_table(synced, stream, cols)
        t_ns = t.column("t_ns").to_numpy().astype(np.int64)
        values = np.stack([t.column(c).to_numpy().astype(np.float64) for c in cols[1:]], axis=1)
        order = np.argsort(t_ns, kind="stable")
        R = body_T_sensor(self.rig, self.sensors.imu)[:3, :3]
        v = values[order]
        return t_ns[order], np.concatenate([v[:, :3] @ R.T, v[:, 3:] @ R.T], axis=1)

    def _steering(self, synced: Path, tables: list[str]) -> tuple[np.ndarray, np.ndarray]:
        stream = f"{self.sensors.can}/signals"
        if self.sensors.can is None or stream not in tables:
            return np.zeros(0, np.int64), np.zeros(0)
        t = synced_api.read_synced_table(synced, stream)
        if self.p.steering_signal not in t.column_names:
            raise ConfigError(f"params.yaml: windows.steering_signal={self.p.steering_signal!r} is not a decoded "
                              f"CAN signal of {synced}/{stream} (signals: {t.column_names[3:12]}...)")
        t_ns = t.column("t_ns").to_numpy().astype(np.int64)
        deg = t.column(self.p.steering_signal).to_numpy(zero_copy_only=False).astype(np.float64)
        keep = np.isfinite(deg)
        order = np.argsort(t_ns[keep], kind="stable")
        return t_ns[keep][order], deg[keep][order]

    def _forward_crop(self) -> tuple[ForwardCrop, np.ndarray]:
        scans = [self.scans[int(s)] for s in self.scan_ids[:10]]
        shift = scans[0].pixel_shift_by_row
        xyz = [destagger(s.xyz_body_m.astype(np.float64) - self.lidar_origin_body_m, shift) for s in scans]
        valid = [destagger(s.valid, shift) for s in scans]
        try:
            return ForwardCrop.measure(xyz, valid, self.p.lidar_fov_deg), shift
        except ValueError as err:
            raise OctoError(f"{self.paths['odometry']}: {err} (first 10 deskewed scans)") from err

    def _rgb(self, frame: int) -> np.ndarray:
        image = self.square_rgb(self.video.frame(frame))
        return np.clip(np.rint(image), 0, 255).astype(np.uint8).transpose(2, 0, 1)

    def _events(self, index: int) -> np.ndarray:
        z = self.bank.frame(index).astype(np.float32).transpose(1, 2, 0)
        return self.square_events(z).transpose(2, 0, 1).astype(np.float16)

    def _lidar(self, scan: int) -> np.ndarray:
        s = self.scans[scan]
        rng = np.linalg.norm(s.xyz_body_m.astype(np.float64) - self.lidar_origin_body_m, axis=-1)
        rng = np.where(s.valid, rng, 0.0)
        return self.crop(destagger(rng, self.pixel_shift)).astype(np.float32)

    def plan_inputs(self) -> PlanInputs:
        """The time bases of the plan."""
        return PlanInputs(self.scan_ids, self.scan_t_ns, self.rgb_frame, self.rgb_t_ns, self.bank.t_ns,
                          self.imu_t_ns, self.traj.span_ns, self.data_start_ns())

    def data_start_ns(self) -> int:
        """Start of split block 0: the first time every windowed sensor has data (first scan, RGB frame, event
        readout and IMU sample), so that the blocks do not depend on how long one sensor ran before the others."""
        return int(max(self.scan_t_ns[0], self.rgb_t_ns[0], self.bank.t_ns[0], self.imu_t_ns[0]))

    def plan_rules(self) -> PlanRules:
        """The params in ns and scans."""
        p = self.p
        step = step_in_scans(self.scan_ids, self.scan_t_ns, p.frame_spacing_s)
        period_ns = int(np.median(np.diff(self.scan_t_ns)))
        stride = {s: int((p.train_stride_s if s == "train" else p.eval_stride_s) * 1e9) for s in SPLITS}
        return PlanRules(p.frames, step, int(p.imu_window_s * 1e9), round(p.imu_window_s * p.imu_rate_hz),
                         int(p.imu_max_gap_ms * 1e6), int(p.max_pair_gap_ms * 1e6), int(p.event_max_gap_ms * 1e6),
                         stride, period_ns // 2, p.min_speed_mps, int(p.split_block_s * 1e9), p.split_cycle)

    def speed_at(self, t_ns: np.ndarray) -> np.ndarray:
        """(M,) body speed (m/s) at main times inside the trajectory span."""
        lin, _ = self.traj.velocities_at(t_ns)
        return np.linalg.norm(lin, axis=1)

    def imu_window(self, t0_ns: int, samples: int, window_ns: int) -> np.ndarray:
        """(T, 6) float32 IMU (body frame) linearly interpolated onto the window's uniform grid."""
        grid = imu_grid_ns(t0_ns, samples, window_ns)
        t = (self.imu_t_ns - t0_ns).astype(np.float64)
        g = (grid - t0_ns).astype(np.float64)
        return np.stack([np.interp(g, t, self.imu_body[:, c]) for c in range(6)], axis=1).astype(np.float32)

    def steering_at(self, t_ns: np.ndarray) -> np.ndarray:
        """(M,) CAN steering angle (deg) linearly interpolated; NaN outside the CAN span or without CAN."""
        if self.steer_t_ns.size < 2:
            return np.full(t_ns.shape, np.nan)
        inside = (t_ns >= self.steer_t_ns[0]) & (t_ns <= self.steer_t_ns[-1])
        x = (t_ns - self.steer_t_ns[0]).astype(np.float64)
        v = np.interp(x, (self.steer_t_ns - self.steer_t_ns[0]).astype(np.float64), self.steer_deg)
        return np.where(inside, v, np.nan)

    def close(self) -> None:
        """Close the video."""
        self.video.close()


def window_arrays(src: WindowSources, plan: WindowPlan, rules: PlanRules, w: int) -> dict[str, np.ndarray]:
    """Every array of `ARRAYS` for window `w` of the plan (no window axis)."""
    slot_t = plan.slot_t_ns[w]
    poses = src.traj.poses_at(slot_t)
    lin, ang = src.traj.velocities_at(slot_t)
    return {
        "rgb": np.stack([src.caches.get("rgb", int(f)) for f in plan.rgb_frame[w]]),
        "events": np.stack([src.caches.get("events", int(i)) for i in plan.event_index[w]]),
        "lidar_range_m": np.stack([src.caches.get("lidar", int(s)) for s in plan.scans[w]]),
        "imu": src.imu_window(int(plan.imu_t0_ns[w]), rules.imu_samples, rules.imu_window_ns),
        "first_T_slot": (np.linalg.inv(poses[0]) @ poses).astype(np.float32),
        "lin_vel_mps": lin.astype(np.float32),
        "ang_vel_radps": ang.astype(np.float32),
        "speed_mps": np.linalg.norm(lin, axis=1).astype(np.float32),
        "steer_deg": src.steering_at(slot_t).astype(np.float32),
    }


def _write_shard(writer: ShardWriter, shard: int, arrays: list[dict[str, np.ndarray]]) -> None:
    for name in ARRAYS:
        path = writer.add_file(SAMPLES_STREAM, f"{shard_dir(shard)}/{name}.npy", kind="npy")
        np.save(path, np.stack([a[name] for a in arrays]))


def _table_rows(src: WindowSources, plan: WindowPlan, sequence: str, first: int, shard: int) -> dict[str, list]:
    ws = range(first, min(first + src.p.windows_per_shard, len(plan)))
    gt = [[int(f) if int(f) in src.gt_frames else -1 for f in plan.rgb_frame[w]] for w in ws]
    return {
        "window": list(ws), "sequence": [sequence] * len(ws), "split": [str(plan.split[w]) for w in ws],
        "shard": [shard] * len(ws), "index": [w - first for w in ws],
        "t_start_ns": [int(plan.slot_t_ns[w, 0]) for w in ws], "t_end_ns": [int(plan.slot_t_ns[w, -1]) for w in ws],
        "imu_t0_ns": [int(plan.imu_t0_ns[w]) for w in ws],
        "scan": [plan.scans[w].tolist() for w in ws], "scan_t_ns": [plan.scan_t_ns[w].tolist() for w in ws],
        "rgb_frame": [plan.rgb_frame[w].tolist() for w in ws], "slot_t_ns": [plan.slot_t_ns[w].tolist() for w in ws],
        "event_frame": [plan.event_index[w].tolist() for w in ws], "gt_frame": gt,
        "mean_speed_mps": [float(plan.mean_speed_mps[w]) for w in ws],
    }


def run(params: WindowsParams, inputs: StageInputs, out: Path) -> int:
    """Run the stage (see the module docstring). Returns 0."""
    p = params
    check_params(p)
    src = WindowSources(p, inputs)
    rules = src.plan_rules()
    plan, rejected = plan_windows(src.plan_inputs(), rules, src.speed_at)
    if len(plan) == 0:
        raise OctoError(f"{inputs['odometry']}: no window could be made ({rejected} candidates rejected); a window "
                        f"needs {p.frames} scans over {(p.frames - 1) * p.frame_spacing_s:.1f} s inside one split "
                        f"block (split_block_s {p.split_block_s}) at min_speed_mps {p.min_speed_mps} or more")
    sequence = out.resolve().parent.name
    with ShardWriter(out, STAGE_NAME, to_jsonable(p), dict(src.paths)) as writer:
        table = writer.table(WINDOWS_TABLE, WINDOWS_SCHEMA)
        writer.write_npz(GEOMETRY_STREAM, GEOMETRY_STREAM, K_rgb=src.square_rgb.K_out,
                         K_events=src.square_events.K_out, lidar_columns=src.crop.columns,
                         pixel_shift_by_row=np.asarray(src.pixel_shift, np.int64))
        figure_arrays: dict[str, np.ndarray] | None = None
        for shard, first in enumerate(progress(range(0, len(plan), p.windows_per_shard), desc="windows",
                                               unit="shard")):
            arrays = [window_arrays(src, plan, rules, w)
                      for w in range(first, min(first + p.windows_per_shard, len(plan)))]
            _write_shard(writer, shard, arrays)
            table.append(_table_rows(src, plan, sequence, first, shard))
            if figure_arrays is None:
                figure_arrays = arrays[0]
        src.close()
        for reason, n in rejected.items():
            writer.count(WINDOWS_TABLE, f"rejected_{reason}", n)
        for split in SPLITS:
            writer.count(WINDOWS_TABLE, split, int(np.sum(plan.split == split)))
        gt_slots = sum(int(f) in src.gt_frames for f in plan.rgb_frame.ravel())
        writer.set_info(WINDOWS_TABLE, sequence=sequence, sensors=vars(src.sensors), step_scans=rules.step_scans,
                        imu_samples=rules.imu_samples, imu_channels=list(IMU_CHANNELS), arrays=ARRAYS,
                        slots_with_ground_truth=gt_slots, slots=int(plan.rgb_frame.size))
        if src.steer_t_ns.size < 2:
            writer.warn(f"windows: no CAN steering ({p.steering_signal}) in {inputs['synced']}: steer_deg is NaN")
        if p.qa_figures and figure_arrays is not None:
            rel = "window_0.png"
            write_window_figure(writer.add_file(QA_STREAM, rel), figure_arrays, sequence)
            writer.qa["figures"] = {"first window": f"{QA_STREAM}/{rel}"}
    return 0
