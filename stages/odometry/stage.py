"""`octo odometry` (`run`): decoded LiDAR scans + their main-clock column times -> a body trajectory on the main
clock, deskewed scans, and (with truth) its accuracy.

Inputs (`stages.odometry.STAGE`): `decoded` (scan ranges and the Ouster metadata, `stages.decode.api`), `synced`
(per-column main times and the VectorNav table, `stages.clock_sync.api`), `rig` (body_T_sensor of the LiDAR and
the IMU), optionally `truth` (the simulator's truth: then every step is scored, `evaluate`).

Steps:
1. points (`points`): XYZ from the sensor's own XYZLut, zero returns dropped, then pixels without a main time,
   then the range crop; per-point main time = its measurement column's time (staggered layout);
2. first pass (`backends`): kiss-icp (default) or rko-lio, one pose per scan at its reference time (latest point);
3. refinement (with `refine_passes` > 0): the whole trajectory smoothed (`fusion`: the LiDAR poses fused with
   the IMU's gyro and accelerometer, biases and gravity estimated, `imu_fusion`; without an IMU, positions under
   a white-jerk prior, `smooth`), then `refine_passes` times: each scan registered to the local map of its window
   with per-point deskew from the current trajectory (`refine`), and the smoothing again;
4. outputs: `poses/` (one row per scan, `schemas`: POSES below), `scans/chunk_NNNNN.npz` (deskewed scans) +
   `scan_index/`, `odometry_report.json`, `qa/odometry.png`; the manifest's `qa` holds `accuracy` (flat
   `<backend>/<step>/<metric>` -> number), `figures` and `report`.

Bad input policy: scans without any column time (e.g. before the Ouster's sync lock) or with fewer than
`MIN_POINTS` usable points are skipped and counted (`streams.input.counts`, and a warning); fewer than
`min_scans` usable scans, no LiDAR in the rig, or rko-lio without an IMU is an `OctoError` naming the fix. An IMU
that covers none of the scans is a warning (the refinement smooths without it); IMU gaps over 50 ms get a loose
constant-velocity factor in the fusion.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.config import to_jsonable
from pipeline.errors import ConfigError, OctoError
from pipeline.progress import progress
from pipeline.rig_bundle import load_rig
from pipeline.shards import ShardSet, ShardWriter
from pipeline.stage_contract import StageInputs
from stages.clock_sync import api as synced_api
from stages.decode import api as decoded_api
from stages.odometry.backends import BackendContext, make_backend
from stages.odometry.fusion import ImuNoise, ImuSeries, LidarPairs, fuse, imu_covers, imu_series
from stages.odometry.layout import (
    FIGURE_FILE,
    INPUT_STREAM,
    POSES,
    POSES_STREAM,
    QA_STREAM,
    REPORT_FILE,
    SCAN_INDEX,
    SCAN_INDEX_STREAM,
    SCANS_STREAM,
    STAGE_NAME,
    STEPS_STREAM,
    chunk_name,
    poses_columns,
)
from stages.odometry.params import OdometryParams, check_params
from stages.odometry.points import ScanGeometry, ScanPoints, scan_points
from stages.odometry.refine import deskew_to_body, extended, refine_pass
from stages.odometry.seed import imu_arrays, seed_twist_from_imu
from stages.odometry.smooth import smooth_positions
from stages.odometry.trajectory import Trajectory, body_velocities

log = logging.getLogger(__name__)
MIN_POINTS = 1000


def _sensor(rig: Any, kind: str, name: str, what: str) -> str | None:
    if name:
        if name not in rig.sensors:
            raise ConfigError(f"params.yaml: odometry.{what}={name!r} is not a sensor of the rig "
                              f"({sorted(rig.sensors)})")
        return name
    found = sorted(n for n, s in rig.sensors.items() if s.kind == kind)
    if len(found) > 1:
        raise ConfigError(f"the rig has several {kind} sensors {found}; set odometry.{what} to one of them")
    return found[0] if found else None


def _matrix(values: tuple[float, ...]) -> np.ndarray:
    return np.asarray(values, np.float64).reshape(4, 4)


@dataclass
class OdometryInputs:
    """The opened inputs of one run."""

    decoded: ShardSet
    synced: ShardSet
    lidar: str
    geometry: ScanGeometry
    body_T_lidar: np.ndarray
    body_T_imu: np.ndarray | None
    imu: pa.Table | None
    scans: list[int]
    skipped: dict[str, int] = field(default_factory=dict)

    def points(self, scan: int, p: OdometryParams) -> ScanPoints:
        """The usable points of decode scan number `scan` (return `p.return_index`)."""
        if p.return_index == "first":
            decoded = decoded_api.read_lidar_scan(self.decoded, self.lidar, scan)
        else:
            try:
                decoded = decoded_api.read_lidar_scan(self.decoded, self.lidar, scan, 2)  # type: ignore[call-arg]
            except (OctoError, TypeError) as err:
                raise ConfigError(f"odometry.return_index='second' but the decoded scans of {self.lidar!r} have no "
                                  f"second return ({err}); use 'first' or decode a dual-return profile") from None
        col = synced_api.lidar_column_times(self.synced, self.lidar, scan)
        return scan_points(scan, decoded.range_mm, col.t_ns, self.geometry, p.min_range_m, p.max_range_m,
                           column_mapped=np.asarray(col.mapped, bool))


def open_inputs(p: OdometryParams, inputs: StageInputs) -> OdometryInputs:
    """Open and check the inputs (OctoError naming the problem and the fix)."""
    decoded_dir, synced_dir, rig_dir = inputs.get("decoded"), inputs.get("synced"), inputs.get("rig")
    if decoded_dir is None or synced_dir is None or rig_dir is None:
        raise ConfigError("octo odometry: --decoded, --synced and --rig are required (the decode and clock-sync "
                          "outputs and the rig bundle)")
    decoded = decoded_api.open_decoded(decoded_dir)
    synced = synced_api.open_synced(synced_dir)
    rig = load_rig(rig_dir).rig
    lidar = _sensor(rig, "ouster_lidar", p.lidar, "lidar")
    if lidar is None:
        raise ConfigError(f"{Path(rig_dir) / 'rig.yaml'} has no ouster_lidar sensor; odometry needs one")
    imu_name = _sensor(rig, "vectornav_imu", p.imu, "imu")
    imu = None
    if imu_name is not None and f"{imu_name}/imu" in synced_api.synced_tables(synced):
        imu = synced_api.read_synced_table(synced, f"{imu_name}/imu")
    body_T_imu = _matrix(rig.sensors[imu_name].body_T_sensor) if imu_name is not None else None
    geometry = ScanGeometry.from_sensor_info(decoded_api.lidar_sensor_info(decoded, lidar))
    try:
        index = synced_api.lidar_scan_index(synced, lidar)
    except OctoError as err:
        raise OctoError(f"{synced_dir}: no LiDAR column times for {lidar!r} ({err}); rerun clock_sync") from None
    scan_ids = index.column("scan").to_numpy()
    first_t = index.column("first_t_ns").to_numpy()
    if "n_mapped_columns" in index.column_names:  # pre-lock scans have negative main times: count, not sign
        timed = index.column("n_mapped_columns").to_numpy() > 0
    elif "pre_lock" in index.column_names:  # -1 = no mapped column; pre-lock times are negative
        timed = first_t != -1
    else:  # outputs before pre-lock mapping: -1 for scans without times, every time >= 0
        timed = first_t >= 0
    scans = [int(s) for s in scan_ids[timed]]
    skipped = {"no_column_times": int((~timed).sum())}
    if len(scans) < p.min_scans:
        raise OctoError(f"{synced_dir}: only {len(scans)} of {len(scan_ids)} LiDAR scans of {lidar!r} have main-clock "
                        f"column times; odometry needs odometry.min_scans={p.min_scans}. Check clock_sync's "
                        "clock_report.json for the LiDAR (sync-pulse lock, pulses) and rerun it")
    return OdometryInputs(decoded, synced, lidar, geometry, _matrix(rig.sensors[lidar].body_T_sensor), body_T_imu,
                          imu, scans, skipped)


class StepLog:
    """Poses after each step, their evaluation when truth exists, and their timings."""

    def __init__(self, truth: Trajectory | None, backend: str, keep: bool = False) -> None:
        self.truth, self.backend, self.keep = truth, backend, keep
        self.steps: dict[str, dict[str, float]] = {}
        self.seconds: dict[str, float] = {}
        self.poses: dict[str, np.ndarray] = {}

    def record(self, step: str, t_ns: np.ndarray, poses: np.ndarray, seconds: float,
               velocities: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Evaluate (with truth) and keep the metrics of `step`."""
        self.seconds[step] = seconds
        if self.keep:
            self.poses[step] = poses.copy()
        if self.truth is None:
            return
        from stages.odometry.evaluate import evaluate

        lin, ang = velocities if velocities is not None else (None, None)
        self.steps[step] = evaluate(Trajectory(t_ns, poses, lin, ang), self.truth)
        log.info("odometry %s %s: %s", self.backend, step, self.steps[step])

    def flat(self) -> dict[str, float]:
        """`<backend>/<step>/<metric>` -> value."""
        return {f"{self.backend}/{s}/{k}": v for s, m in self.steps.items() for k, v in m.items()}


def first_pass(p: OdometryParams, job: OdometryInputs, writer: ShardWriter) -> tuple[np.ndarray, np.ndarray,
                                                                                       np.ndarray]:
    """Run the backend over every usable scan: (scan ids (N,), t_ref_ns (N,), world_T_body (N,4,4))."""
    seed = np.zeros(6)
    t_first = None
    ids, t_ref, poses = [], [], []
    backend = None
    for scan in progress(job.scans, total=len(job.scans), desc="odometry", unit="scan"):
        pts = job.points(scan, p)
        for k, v in pts.counts.items():
            writer.count(INPUT_STREAM, f"pixels_{k}", v)
        if pts.xyz.shape[0] < MIN_POINTS or np.unique(pts.t_ns).size < 2:
            job.skipped["too_few_points"] = job.skipped.get("too_few_points", 0) + 1
            continue
        if backend is None:
            t_first = pts.t_ref_ns
            seed = initial_twist(p, job, t_first, writer)
            context = BackendContext(job.body_T_lidar, job.body_T_imu, job.imu, seed, 0.1)
            backend = make_backend(p, context)
        poses.append(backend.register(pts))
        ids.append(scan)
        t_ref.append(pts.t_ref_ns)
    if len(ids) < p.min_scans:
        raise OctoError(f"odometry: only {len(ids)} usable LiDAR scans (skipped: {job.skipped}); need at least "
                        f"odometry.min_scans={p.min_scans}. Check that clock_sync mapped the LiDAR columns "
                        "(its clock_report.json) and that the recording holds scans")
    P = np.asarray(poses)
    P = np.linalg.inv(P[0]) @ P  # world = body at the first scan's reference time
    t = np.asarray(t_ref, np.int64)
    if np.any(np.diff(t) <= 0):
        raise OctoError(f"odometry: LiDAR scan reference times are not increasing ({job.lidar}); rerun clock_sync")
    return np.asarray(ids, np.int64), t, P


def initial_twist(p: OdometryParams, job: OdometryInputs, t_first_ns: int, writer: ShardWriter) -> np.ndarray:
    """The body twist at the first scan (`seed`), zero when `seed_velocity` is "zero" or no standstill exists."""
    if p.seed_velocity == "zero":
        return np.zeros(6)
    if job.imu is None or job.body_T_imu is None:
        writer.warn("odometry: no synced IMU to seed the first scan's motion; assuming the car starts at rest")
        return np.zeros(6)
    t, acc, gyr = imu_arrays(job.imu, job.body_T_imu)
    twist = seed_twist_from_imu(t, acc, gyr, t_first_ns)
    if twist is None:
        writer.warn("odometry: no IMU standstill before the first scan; its motion prior is zero (a start at "
                    "speed may fail, kiss-icp#151)")
        return np.zeros(6)
    writer.set_info(INPUT_STREAM, seed_twist_body=[float(x) for x in twist])
    return twist


def run(params: OdometryParams, inputs: StageInputs, out: Path) -> int:
    """Run the stage (see the module docstring). Returns 0."""
    check_params(params)
    job = open_inputs(params, inputs)
    truth = None
    shard_inputs: dict[str, Path] = {k: Path(v) for k, v in inputs.items() if v is not None}
    if inputs.get("truth") is not None:
        from stages.odometry.evaluate import truth_trajectory
        from stages.simulate.api import open_truth, truth_table

        run_ = open_truth(Path(inputs["truth"]))  # type: ignore[arg-type]
        truth = truth_trajectory(truth_table(run_, "trajectory"))
        shard_inputs["truth"] = run_.directory
    with ShardWriter(out, STAGE_NAME, to_jsonable(params), shard_inputs) as writer:
        steps = StepLog(truth, params.backend, params.keep_steps)
        t0 = time.perf_counter()
        ids, t_ref, poses = first_pass(params, job, writer)
        steps.record("first_pass", t_ref, poses, time.perf_counter() - t0)
        poses, velocities = refine(params, job, ids, t_ref, poses, steps, writer.warn)
        write_outputs(params, job, writer, ids, t_ref, poses, velocities, steps)
    return 0


def refine(p: OdometryParams, job: OdometryInputs, ids: np.ndarray, t_ref: np.ndarray, poses: np.ndarray,
           steps: StepLog, warn: Callable[[str], None]) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """The refinement (see the module docstring): the trajectory smoothed, then `refine_passes` times a local-map
    pass and the smoothing again. Returns the final poses and body velocities; `warn` takes the run's warnings."""
    if p.refine_passes == 0:
        velocities = body_velocities(t_ref, poses)
        steps.record("final", t_ref, poses, 0.0, velocities)
        return poses, velocities
    read: Callable[[int], ScanPoints] = lambda pos: job.points(int(ids[pos]), p)  # noqa: E731
    smoother = make_smoother(p, job, t_ref, warn)
    poses, velocities = smoother(poses, steps, "0")
    for k in range(1, p.refine_passes + 1):
        t0 = time.perf_counter()
        poses, _ = refine_pass(t_ref, poses, read, job.body_T_lidar, p.refine_window, p.refine_voxel_m,
                               p.refine_max_corr_m, p.refine_iterations)
        steps.record(f"refine_{k}", t_ref, poses, time.perf_counter() - t0)
        poses, velocities = smoother(poses, steps, str(k))
    steps.record("final", t_ref, poses, 0.0, velocities)
    return poses, velocities


Smoother = Callable[[np.ndarray, StepLog, str], tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]]


def make_smoother(p: OdometryParams, job: OdometryInputs, t_ref: np.ndarray, warn: Callable[[str], None]) -> Smoother:
    """The whole-trajectory smoothing step: (poses (N,4,4), steps, label) -> (poses, (linear, angular) body
    velocities), recorded as step `imu_fusion_<label>` (`imu_fusion` and an IMU covering the scans),
    `smooth_<label>` (else `smooth`) or not at all (poses unchanged, velocities from their differences)."""
    imu = None
    if p.imu_fusion and job.imu is not None and job.body_T_imu is not None and job.imu.num_rows >= 2:
        imu = imu_series(*imu_arrays(job.imu, job.body_T_imu), job.body_T_imu)
        if not imu_covers(t_ref, imu).any():
            warn("odometry: the synced IMU covers none of the LiDAR scans; the refinement smooths without it "
                 "(check clock_sync's IMU mapping)")
            imu = None
    if imu is not None:
        return _fusion_smoother(p, imu, t_ref)

    def smoothed(poses: np.ndarray, steps: StepLog, label: str) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        if not p.smooth:
            return poses, body_velocities(t_ref, poses)
        t0 = time.perf_counter()
        poses = poses.copy()
        poses[:, :3, 3] = smooth_positions(t_ref, poses[:, :3, 3], p.smooth_lidar_sigma_m, p.smooth_jerk_sigma_mps3)
        steps.record(f"smooth_{label}", t_ref, poses, time.perf_counter() - t0)
        return poses, body_velocities(t_ref, poses)
    return smoothed


def _fusion_smoother(p: OdometryParams, imu: ImuSeries, t_ref: np.ndarray) -> Smoother:
    """`make_smoother`'s LiDAR-inertial step (`fusion.fuse`)."""
    noise = ImuNoise(p.imu_gyro_noise_radps_sqrt_hz, p.imu_accel_noise_mps2_sqrt_hz, p.imu_gyro_bias_radps,
                     p.imu_accel_bias_mps2)
    pairs = LidarPairs(p.fusion_pair_scans, p.fusion_lidar_sigma_m, p.fusion_lidar_sigma_rad)

    def fused(poses: np.ndarray, steps: StepLog, label: str) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        t0 = time.perf_counter()
        out = fuse(t_ref, poses, imu, noise, pairs)
        velocities = (out.linear_mps, out.angular_radps)
        steps.record(f"imu_fusion_{label}", t_ref, out.world_T_body, time.perf_counter() - t0, velocities)
        log.info("odometry imu_fusion_%s: gyro bias %s rad/s, accelerometer bias %s m/s^2", label,
                 np.round(out.gyro_bias_radps, 6), np.round(out.accel_bias_mps2, 4))
        return out.world_T_body, velocities
    return fused


def write_outputs(p: OdometryParams, job: OdometryInputs, writer: ShardWriter, ids: np.ndarray, t_ref: np.ndarray,
                  poses: np.ndarray, velocities: tuple[np.ndarray, np.ndarray], steps: StepLog) -> None:
    """poses/, scans/ + scan_index/, the report, the QA figure, the manifest's qa."""
    lin, ang = velocities
    cols = poses_columns(ids, t_ref, poses, lin, ang)
    writer.table(POSES_STREAM, POSES).append(cols)
    writer.set_info(POSES_STREAM, backend=p.backend, frame="world_T_body: body x forward, y left, z up; world = "
                    "body at the first scan", t_ns="deskew reference time of the scan (its latest point)")
    for reason, n in job.skipped.items():
        if n:
            writer.count(INPUT_STREAM, f"skipped_{reason}", n)
            writer.warn(f"odometry: {n} LiDAR scans skipped ({reason})")
    for step, P in steps.poses.items():
        slin, sang = body_velocities(t_ref, P)
        writer.table(f"{STEPS_STREAM}/{step}", POSES).append(poses_columns(ids, t_ref, P, slin, sang))
    if p.write_scans:
        write_scans(p, job, writer, ids, t_ref, poses)
    report: dict[str, Any] = {"backend": p.backend, "scans": int(ids.size), "skipped": job.skipped,
                              "seconds": steps.seconds, "accuracy": steps.steps}
    if steps.truth is not None and p.figure:
        from stages.odometry.qa_figure import write_figure

        path = writer.add_file(QA_STREAM, FIGURE_FILE)
        write_figure(path, Trajectory(t_ref, poses, lin, ang), steps.truth, p.backend)
        writer.qa["figures"] = {"odometry: trajectory vs truth, errors over time": f"{QA_STREAM}/{FIGURE_FILE}"}
    (writer.path / REPORT_FILE).write_text(json.dumps(report, indent=2, sort_keys=True))
    writer.qa["report"] = REPORT_FILE
    writer.qa["accuracy"] = steps.flat()
    writer.qa["seconds"] = steps.seconds


def write_scans(p: OdometryParams, job: OdometryInputs, writer: ShardWriter, ids: np.ndarray, t_ref: np.ndarray,
                poses: np.ndarray) -> None:
    """Deskewed scans in the body frame at their reference time, staggered (H,W,3) float32 + (H,W) valid mask,
    `scans_per_chunk` per NPZ, and the index table (scan, t_ns, chunk, row, n_valid)."""
    traj = extended(Trajectory(t_ref, poses))
    h, w = job.geometry.shape
    index: dict[str, list[Any]] = {"scan": [], "t_ns": [], "chunk": [], "row": [], "n_valid": []}
    for c0 in range(0, ids.size, p.scans_per_chunk):
        sl = range(c0, min(ids.size, c0 + p.scans_per_chunk))
        xyz = np.zeros((len(sl), h, w, 3), np.float32)
        valid = np.zeros((len(sl), h, w), bool)
        name = chunk_name(c0 // p.scans_per_chunk)
        for row, pos in enumerate(sl):
            pts = job.points(int(ids[pos]), p)
            body = deskew_to_body(pts, traj, job.body_T_lidar, int(t_ref[pos]))
            xyz[row].reshape(-1, 3)[pts.pixel] = body
            valid[row].reshape(-1)[pts.pixel] = True
            for k, v in (("scan", int(ids[pos])), ("t_ns", int(t_ref[pos])), ("chunk", name), ("row", row),
                         ("n_valid", int(pts.pixel.size))):
                index[k].append(v)
        writer.write_npz(SCANS_STREAM, name, compressed=True, xyz_body_m=xyz, valid=valid,
                         scan=ids[sl.start:sl.stop], t_ns=t_ref[sl.start:sl.stop],
                         pixel_shift_by_row=job.geometry.pixel_shift_by_row)
    writer.table(SCAN_INDEX_STREAM, SCAN_INDEX).append(index)
    writer.set_info(SCANS_STREAM, layout="staggered", frame="body at the scan's t_ns", shape=[h, w],
                    dtype="float32")
