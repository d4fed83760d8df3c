"""`octo ground-truth` (`run`): deskewed scans + trajectory -> depth and ego-motion flow for the left RGB camera
and every event camera, at each sample frame's own mid-exposure time, with (given truth) their accuracy.

Inputs (`stages.ground_truth.STAGE`): `odometry` (deskewed scans, the trajectory: `stages.odometry.api`),
`synced` (frame mid-exposure times, LiDAR column times: `stages.clock_sync.api`), `decoded` (the Ouster
metadata: beam directions), `rig` (cameras, body_T_sensor), optionally `truth` (the simulator's: then the
labels are scored, `scoring`).

Per sample (`samples`, in time order): the scans of the window (`window_scans` each side, within `max_travel_m`
of the body at the sample time) in the world frame, their dynamic points removed (`free_space`, labelled once
per scan in a rolling `scan_window`), optionally the voxel-consistency filter; per camera (`label`): the points
moved into the rectified camera at the sample time, z-buffer, see-through test, surface average, edge ring
dropped, dynamic mask (the projected dynamic points of the nearest scans, dilated) and extra masks (`masks`)
cleared; the flow to the frame `flow_gap_frames` on (`flow`) from the stored (rounded) depth; written in chunks
(`writer`). `method: reference` writes the reference's labels instead (`reference`).

Bad input policy: no LiDAR or no left RGB camera in the rig, no synced frame table, or fewer than 2 poses is an
`OctoError` naming the fix; samples outside the trajectory span are skipped and counted (manifest
`streams.samples.counts`); a camera without calibration is a `ConfigError` naming rig.yaml.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.camera_geometry import RectifiedCamera, rectified_cameras
from pipeline.config import to_jsonable
from pipeline.errors import ConfigError, OctoError
from pipeline.progress import progress
from pipeline.rig_bundle import load_rig, pick_sensor
from pipeline.shards import ShardWriter
from pipeline.stage_contract import StageInputs
from stages.clock_sync import api as synced_api
from stages.decode import api as decoded_api
from stages.ground_truth import zbuffer
from stages.ground_truth.encoding import decode_depth_m, encode_depth_cm, encode_flow
from stages.ground_truth.flow import ego_flow
from stages.ground_truth.free_space import BeamGrid
from stages.ground_truth.label import ProjectionRule, dilated_mask, label_depth
from stages.ground_truth.layout import QA_STREAM, REPORT_FILE, STAGE_NAME
from stages.ground_truth.masks import MaskSource, mask_source
from stages.ground_truth.params import GroundTruthParams, check_params
from stages.ground_truth.qa_figure import FigureFrame, write_figures
from stages.ground_truth.reference import reference_depth, voxel_consistent
from stages.ground_truth.samples import Samples, choose_samples, nearest_index, window_positions
from stages.ground_truth.scan_window import DynamicRule, ScanWindow, WorldScan, world_scan
from stages.ground_truth.writer import CameraShards
from stages.odometry import api as odometry_api

SAMPLES_STREAM = "samples"


def _matrix(values: Any) -> np.ndarray:
    return np.asarray(values, np.float64).reshape(4, 4)


@dataclass(frozen=True)
class GroundTruthJob:
    """Everything opened from the inputs."""

    synced: Path
    odometry: Path
    lidar: str
    rgb: RectifiedCamera
    cameras: tuple[RectifiedCamera, ...]
    body_T_lidar: np.ndarray
    grid: BeamGrid
    traj: odometry_api.Trajectory
    scan_ids: np.ndarray
    scan_t_ns: np.ndarray
    frame: np.ndarray
    frame_t_ns: np.ndarray
    body_positions_m: np.ndarray
    frame_source: str


def frame_times(synced: Path, rgb: str) -> tuple[np.ndarray, np.ndarray, str]:
    """The left RGB camera's frames and mid-exposure main times: (frame (F,) int64, t_ns (F,) int64, the synced
    table they come from). From `<rgb>/frames` (the video's frames); a recording without the video topic but with
    the FLIR metadata (one message per frame, e.g. `octo simulate --no-camera-pixels`) takes `<rgb>/meta`, frame =
    its row (the caller warns: those indices are not video frame numbers)."""
    tables = synced_api.synced_tables(synced)
    if f"{rgb}/frames" in tables:
        t = synced_api.read_synced_table(synced, f"{rgb}/frames", ["frame", "t_ns"])
        return (t.column("frame").to_numpy().astype(np.int64), t.column("t_ns").to_numpy().astype(np.int64),
                f"{rgb}/frames")
    if f"{rgb}/meta" in tables:
        t_ns = synced_api.read_synced_table(synced, f"{rgb}/meta", ["t_ns"]).column("t_ns").to_numpy()
        return np.arange(t_ns.size, dtype=np.int64), t_ns.astype(np.int64), f"{rgb}/meta"
    raise OctoError(f"{synced}: no synced frame table {rgb}/frames (nor {rgb}/meta); the left RGB camera's frame "
                    "times come from clock_sync (check its clock_report.json for the camera)")


def open_job(p: GroundTruthParams, inputs: StageInputs) -> GroundTruthJob:
    """Open and check the inputs (OctoError / ConfigError naming the problem and the fix)."""
    missing = [k for k in ("odometry", "synced", "decoded", "rig") if inputs.get(k) is None]
    if missing:
        raise ConfigError(f"octo ground-truth: missing inputs {missing} (--odometry, --synced, --decoded, --rig)")
    rig_dir = Path(inputs["rig"])  # type: ignore[arg-type]
    rig = load_rig(rig_dir).rig
    rig_file = str(rig_dir / "rig.yaml")
    lidar = pick_sensor(rig, "ouster_lidar", p.lidar, "ground_truth.lidar")
    rgb_name = pick_sensor(rig, "flir_camera", p.rgb_camera, "ground_truth.rgb_camera", "left")
    need = "the ground-truth stage projects depth into it"
    rgb = rectified_cameras(rig, rig_file, "flir_camera", [rgb_name], p.rectify, need)[rgb_name]
    cams = [rgb]
    if p.event_cameras:
        events = sorted(n for n, s in rig.sensors.items() if s.kind == "event_camera")
        if events:
            cams += list(rectified_cameras(rig, rig_file, "event_camera", events, p.rectify, need).values())
    odometry = Path(inputs["odometry"])  # type: ignore[arg-type]
    synced = Path(inputs["synced"])  # type: ignore[arg-type]
    index = odometry_api.scan_index(odometry)
    scan_ids = index.column("scan").to_numpy().astype(np.int64)
    scan_t = index.column("t_ns").to_numpy().astype(np.int64)
    if scan_ids.size < 2:
        raise OctoError(f"{odometry}: {scan_ids.size} deskewed scans; ground truth needs at least 2 (rerun "
                        "odometry with write_scans: true)")
    frame, frame_t_ns, frame_source = frame_times(synced, rgb_name)
    geometry = odometry_api.ScanGeometry.from_sensor_info(
        decoded_api.lidar_sensor_info(Path(inputs["decoded"]), lidar))  # type: ignore[arg-type]
    traj = odometry_api.trajectory(odometry)
    return GroundTruthJob(synced, odometry, lidar, rgb, tuple(cams), _matrix(rig.sensors[lidar].body_T_sensor),
                          BeamGrid.from_directions(geometry.direction, geometry.pixel_shift_by_row, geometry.offset_m),
                          traj, scan_ids, scan_t, frame, frame_t_ns, traj.poses_at(scan_t)[:, :3, 3], frame_source)


def projection_rule(p: GroundTruthParams) -> ProjectionRule:
    """The projection settings of the params."""
    return ProjectionRule(p.min_depth_m, p.max_depth_m, p.visibility_radius_deg, p.visibility_radius_m,
                          p.visibility_rel, p.surface_band_rel, p.fill_holes, p.edge_rel, p.mask_dilate_deg)


def scan_window(p: GroundTruthParams, job: GroundTruthJob) -> ScanWindow:
    """The rolling window of world-frame scans, dynamic points labelled by free-space carving."""

    def make(pos: int, deskewed: odometry_api.DeskewedScan) -> WorldScan:
        col = synced_api.lidar_column_times(job.synced, job.lidar, deskewed.scan)
        return world_scan(pos, deskewed, col.t_ns, col.mapped, job.traj, job.body_T_lidar, job.grid)

    rule = DynamicRule(p.dynamic_window_scans, p.dynamic_voter_stride, p.dynamic_min_votes, p.dynamic_margin_m,
                       p.dynamic_margin_rel)
    return ScanWindow(odometry_api.iter_deskewed_scans(job.odometry), make, int(job.scan_ids.size), job.grid, rule)


@dataclass
class SampleLabels:
    """One camera's labels of one sample (depth rounded to cm, as stored)."""

    camera: RectifiedCamera
    depth_m: np.ndarray
    depth_cm: np.ndarray
    flow_px: np.ndarray
    dynamic_mask: np.ndarray
    world_T_rect: np.ndarray


def label_sample(p: GroundTruthParams, job: GroundTruthJob, window: ScanWindow, samples: Samples, s: int,
                 masks: MaskSource, rule: ProjectionRule) -> tuple[list[SampleLabels], int]:
    """Our labels of sample `s` for every camera, and the number of scans accumulated.

    The window's points are projected into every camera at the sample time; the points that land in some image
    are labelled for motion (`ScanWindow.label`, once per point); the dynamic ones are left out of the depth,
    and those of the scans within mask_window_scans of the nearest scan make the image's dynamic mask."""
    j0, t, t2 = int(samples.lidar_pos[s]), int(samples.t_ns[s]), int(samples.flow_t_ns[s])
    body_t, body_t2 = job.traj.poses_at(np.array([t, t2]))
    pos = window_positions(j0, p.window_scans, job.scan_ids.size, job.body_positions_m, body_t[:3, 3],
                           p.max_travel_m)
    scans = [window.get(int(k)) for k in pos]
    sizes = np.array([sc.points_world_m.shape[0] for sc in scans])
    starts = np.concatenate([[0], np.cumsum(sizes)])
    points = np.concatenate([sc.points_world_m for sc in scans])
    poses = {}
    projected = {}
    for cam in job.cameras:
        poses[cam.name] = body_t @ cam.body_T_rect
        projected[cam.name] = zbuffer.project(points, np.linalg.inv(poses[cam.name]), cam.K, cam.width, cam.height,
                                              p.min_depth_m, p.max_depth_m)
    in_view = np.zeros(points.shape[0], bool)
    for pix, _ in projected.values():
        in_view |= pix >= 0
    for i, sc in enumerate(scans):
        window.label(sc, np.flatnonzero(in_view[starts[i]:starts[i + 1]]))
    dynamic = np.concatenate([sc.dynamic for sc in scans])
    near = np.repeat(np.abs(pos - j0) <= p.mask_window_scans, sizes)
    drop = dynamic.copy()
    if p.voxel_filter:
        cand = np.flatnonzero(in_view & ~dynamic)
        tags = np.repeat(np.arange(len(scans)), sizes)[cand]
        drop[cand[~voxel_consistent(points[cand].astype(np.float64), tags, p.voxel_m, p.voxel_min_scans)]] = True
    out = []
    for cam in job.cameras:
        pix, z = projected[cam.name]
        mask = dilated_mask(pix[dynamic & near & (pix >= 0)], cam, p.mask_dilate_deg)
        extra = masks.mask(cam.name, int(samples.frame[s]), (cam.height, cam.width))
        if extra is not None:
            mask = mask | extra
        depth = label_depth(np.where(drop, -1, pix), z, mask, cam, rule)
        depth_cm = encode_depth_cm(depth.depth_m)
        depth_q = decode_depth_m(depth_cm)  # flow and scores from the depth as stored
        world_T_rect = poses[cam.name]
        flow = ego_flow(depth_q, cam.K, np.linalg.inv(body_t2 @ cam.body_T_rect) @ world_T_rect)
        out.append(SampleLabels(cam, depth_q, depth_cm, flow, mask, world_T_rect))
    return out, int(pos.size)


def reference_sample(p: GroundTruthParams, job: GroundTruthJob, window: ScanWindow, samples: Samples, s: int,
                     masks: MaskSource) -> tuple[list[SampleLabels], int, int]:
    """The reference method's labels of sample `s` (its nearest scan r, at r's time; flow to scan r + gap):
    the labels, the flow target scan position (-1: none) and the number of scans accumulated."""
    n = job.scan_ids.size
    r = int(samples.lidar_pos[s])
    pos = np.arange(max(0, r - p.reference_window), min(n, r + p.reference_window + 1))
    scans = [window.get(int(k)) for k in pos]
    poses = job.traj.poses_at(job.scan_t_ns[pos])
    ref = poses[int(np.flatnonzero(pos == r)[0])]
    r2 = r + p.reference_flow_gap_scans
    pose2 = job.traj.poses_at(job.scan_t_ns[[r2]])[0] if r2 < n else None
    out = []
    for cam in job.cameras:
        scan_T = [np.linalg.inv(P @ cam.body_T_rect) for P in poses]
        world_T_rect = ref @ cam.body_T_rect
        extra = masks.mask(cam.name, int(samples.frame[s]), (cam.height, cam.width))
        depth_cm = encode_depth_cm(reference_depth([sc.points_world_m for sc in scans], scan_T,
                                                   np.linalg.inv(world_T_rect), cam, p.voxel_m, p.voxel_min_scans,
                                                   extra))
        depth = decode_depth_m(depth_cm)
        if pose2 is None:
            flow = np.full(depth.shape + (2,), np.nan, np.float32)
        else:
            flow = ego_flow(depth, cam.K, np.linalg.inv(pose2 @ cam.body_T_rect) @ world_T_rect)
        dyn = extra if extra is not None else np.zeros(depth.shape, bool)
        out.append(SampleLabels(cam, depth, depth_cm, flow, dyn, world_T_rect))
    return out, (r2 if r2 < n else -1), int(pos.size)


def _flow_target(job: GroundTruthJob, frame: int, gap: int) -> tuple[int, int] | None:
    """(frame + gap, its synced time) when that frame exists and lies inside the trajectory span."""
    hit = np.flatnonzero(job.frame == frame + gap)
    if hit.size == 0:
        return None
    t = int(job.frame_t_ns[hit[0]])
    lo, hi = job.traj.span_ns
    return (frame + gap, t) if lo <= t <= hi else None


def score_sample(scorer: Any, job: GroundTruthJob, p: GroundTruthParams, samples: Samples, s: int,
                 ours: list[SampleLabels] | None, ref: list[SampleLabels] | None, ref_target: int) -> None:
    """Add sample `s`'s labels (ours at its gap and at one frame; the reference at its scan gap) to the scorer."""
    frame = int(samples.frame[s])
    for lab in ours or []:
        flows = {f"flow_gap{p.flow_gap_frames}": (lab.flow_px, int(samples.flow_frame[s]))}
        one = _flow_target(job, frame, 1)
        if one is not None and p.flow_gap_frames != 1:
            T = (np.linalg.inv(job.traj.poses_at(np.array([one[1]]))[0] @ lab.camera.body_T_rect)
                 @ lab.world_T_rect)
            flows["flow_gap1"] = (ego_flow(lab.depth_m, lab.camera.K, T), one[0])
        scorer.add("ours", lab.camera, frame, lab.depth_m, flows)
    if ref is not None and ref_target >= 0:
        target = int(job.frame[nearest_index(job.frame_t_ns, job.scan_t_ns[[ref_target]])[0]])
        for lab in ref:
            scorer.add("reference", lab.camera, frame, lab.depth_m,
                       {f"flow_gap{p.reference_flow_gap_scans}scans": (lab.flow_px, target)})


def figure_sample(samples: Samples, scorer: Any) -> int:
    """The sample drawn in the QA figures: the middle one (with truth: the scored one nearest the middle)."""
    mid = len(samples) // 2
    if scorer is None or not scorer.frames:
        return mid
    scored = np.flatnonzero(np.isin(samples.frame, np.fromiter(scorer.frames, np.int64)))
    return int(scored[np.argmin(np.abs(scored - mid))]) if scored.size else mid


def figure_frames(samples: Samples, s: int, scorer: Any, ours: list[SampleLabels] | None,
                  ref: list[SampleLabels] | None) -> list[FigureFrame]:
    """The QA figure frames of sample `s`: our labels with the reference's beside them (method reference: its
    labels alone), truth depth (and, for ours, truth flow over our gap) when the frame is scored."""
    frame, frame2 = int(samples.frame[s]), int(samples.flow_frame[s])
    refs = {lab.camera.name: lab.depth_m for lab in ref or []} if ours is not None else {}
    out = []
    for lab in ours if ours is not None else ref or []:
        truth_depth = truth_flow = None
        if scorer is not None and scorer.wants(frame):
            truth_depth, truth_flow = scorer.truth_labels(lab.camera, frame, frame2)
            truth_flow = truth_flow if ours is not None else None
        out.append(FigureFrame(lab.camera, frame, int(samples.t_ns[s]), lab.depth_m, lab.flow_px,
                               refs.get(lab.camera.name), truth_depth, truth_flow))
    return out


def run(params: GroundTruthParams, inputs: StageInputs, out: Path) -> int:
    """Run the stage (see the module docstring). Returns 0."""
    p = params
    check_params(p)
    if p.method == "reference" and p.sample != "lidar":
        raise ConfigError("params.yaml: ground_truth.method=reference pairs each LiDAR scan with its nearest frame; "
                          "set sample: lidar")
    job = open_job(p, inputs)
    order = np.argsort(job.frame_t_ns, kind="stable")
    samples, counts = choose_samples(p.sample, job.frame[order], job.frame_t_ns[order], job.scan_t_ns,
                                     job.traj.span_ns, int(p.max_pair_gap_ms * 1e6), p.flow_gap_frames)
    if len(samples) == 0:
        raise OctoError(f"{inputs['synced']}: no frame of {job.rgb.name} can be labelled ({counts}); the frames "
                        "must lie inside the odometry trajectory's span with a frame flow_gap_frames later")
    shard_inputs = {k: Path(v) for k, v in inputs.items() if v is not None}
    scorer = None
    if inputs.get("truth") is not None:
        from stages.ground_truth.scoring import Scorer

        scorer = Scorer.open(Path(inputs["truth"]), Path(inputs["decoded"]), job.lidar,  # type: ignore[arg-type]
                             job.rgb.name, samples.frame, p.max_eval_frames)
    masks = mask_source(p.mask_dir)
    rule = projection_rule(p)
    seconds = {"ours": 0.0, "reference": 0.0, "scoring": 0.0}
    drawn = figure_sample(samples, scorer) if p.figure else -1
    figures: list[FigureFrame] = []
    with ShardWriter(out, STAGE_NAME, to_jsonable(p), shard_inputs) as writer:
        if job.frame_source.endswith("/meta"):
            writer.warn(f"ground_truth: {inputs['synced']} has no {job.rgb.name}/frames (no video); frame times "
                        f"from {job.frame_source}, frame = its row")
        shards = {cam.name: CameraShards(writer, cam, p.frames_per_chunk, p.flow_gap_frames) for cam in job.cameras}
        window = scan_window(p, job)
        for s in progress(range(len(samples)), desc="ground truth", unit="frame"):
            frame = int(samples.frame[s])
            scored = scorer is not None and scorer.wants(frame)
            ours = ref = None
            t0 = time.perf_counter()
            if p.method == "ours" or scored:
                ours, n_scans = label_sample(p, job, window, samples, s, masks, rule)
            t1 = time.perf_counter()
            ref_target = -1
            if p.method == "reference" or (scored and p.compare_reference):
                ref, ref_target, n_ref = reference_sample(p, job, window, samples, s, masks)
            t2 = time.perf_counter()
            seconds["ours"] += t1 - t0
            seconds["reference"] += t2 - t1
            stored = ours if p.method == "ours" else ref
            assert stored is not None
            if s == drawn:
                figures = figure_frames(samples, s, scorer, ours, ref)
            j0 = int(samples.lidar_pos[s])
            for lab in stored:
                if p.method == "ours":
                    shards[lab.camera.name].add(lab.depth_cm, encode_flow(lab.flow_px), lab.dynamic_mask, frame,
                                                int(samples.t_ns[s]), int(samples.flow_frame[s]),
                                                int(samples.flow_t_ns[s]), n_scans, int(job.scan_ids[j0]))
                else:
                    t_flow = int(job.scan_t_ns[ref_target]) if ref_target >= 0 else -1
                    shards[lab.camera.name].add(lab.depth_cm, encode_flow(lab.flow_px), lab.dynamic_mask, frame,
                                                int(job.scan_t_ns[j0]), -1, t_flow, n_ref, int(job.scan_ids[j0]))
            gone = window.release_before(j0 - max(p.window_scans, p.reference_window, p.mask_window_scans))
            if scorer is not None:
                t3 = time.perf_counter()
                for scan in gone:
                    scorer.add_scan(scan)
                if scored:
                    score_sample(scorer, job, p, samples, s, ours, ref, ref_target)
                seconds["scoring"] += time.perf_counter() - t3
        if scorer is not None:
            for scan in window.release_before(job.scan_ids.size + p.dynamic_window_scans + 1):
                scorer.add_scan(scan)
        for cam in job.cameras:
            shards[cam.name].flush()
            writer.set_info(f"{cam.name}/frames", camera=cam.info(), method=p.method, frames=shards[cam.name].written,
                            flow_gap_frames=p.flow_gap_frames if p.method == "ours" else None)
        for key, n in counts.items():
            writer.count(SAMPLES_STREAM, key, n)
        writer.set_info(SAMPLES_STREAM, rule=p.sample, samples=len(samples), seconds=seconds,
                        frames_per_s=len(samples) / max(seconds["ours"] + seconds["reference"], 1e-9))
        if scorer is not None:
            write_report(writer, scorer, p, job, seconds, len(samples))
        if figures:
            writer.qa["figures"] = write_figures(writer, QA_STREAM, figures, Path(inputs["decoded"]),  # type: ignore[arg-type]
                                                 job.rgb.name)
    return 0


def write_report(writer: ShardWriter, scorer: Any, p: GroundTruthParams, job: GroundTruthJob,
                 seconds: dict[str, float], n_samples: int) -> None:
    """`ground_truth_report.json` and the manifest's qa (flat accuracy)."""
    from stages.ground_truth.evaluate import flatten

    report = {"metrics": scorer.report(), "samples": n_samples, "scored_frames": len(scorer.frames),
              "seconds": seconds, "method": p.method,
              "cameras": {cam.name: cam.info() for cam in job.cameras}}
    (writer.path / REPORT_FILE).write_text(json.dumps(to_jsonable(report), indent=2, sort_keys=True))
    writer.qa["report"] = REPORT_FILE
    writer.qa["accuracy"] = flatten(report["metrics"])
