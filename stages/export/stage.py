"""`octo export` (`run`): one sequence's stage outputs -> the released OctoSense layout in `<sequence>/release/`.

Files (flat, the released names; `stages.export.*_h5` say what each holds and where ours differs): `data.h5`,
`events.h5`, `rgb_left_rect_depth.h5` and `flow.h5` (the left RGB camera's ground truth; ours beside them:
`ev_<side>_rect_depth.h5`, `ev_<side>_flow.h5` for each event camera), `img_<side>.mp4` (our
decoded video, stream-copied: frame j is `img/<side>/t[j]`), `metadata.jsonl` (one record), and our
`_manifest.json`. The finished files are checked against `schemas/release_schema.yaml`
(`pipeline.release_schema`) before the output is completed: a mismatch is an error, never a release.

Needs a rig with an Ouster, a VectorNav, a left RGB and a left event camera (what every released sequence has);
GPS and CAN groups are written when the recording has them.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np

from pipeline.config import to_jsonable
from pipeline.errors import OctoError
from pipeline.release_schema import validate_release
from pipeline.rig_bundle import body_T_sensor, load_rig
from pipeline.shards import ShardWriter
from pipeline.stage_contract import StageInputs
from schemas.rig import Rig
from stages.clock_sync import api as synced_api
from stages.decode import api as decoded_api
from stages.export import data_h5, events_h5, metadata
from stages.export.depth_h5 import write_depth_and_flow
from stages.export.names import ReleaseNames
from stages.export.params import ExportParams, check_params
from stages.ground_truth import api as gt_api
from stages.odometry import api as odometry_api

STAGE_NAME = "export"
FILES = ""  # the release's files lie at the top of the output directory (the manifest's stream "")


def _names(rig: Rig, rig_dir: Path) -> ReleaseNames:
    names = ReleaseNames.of(rig)
    missing = [what for what, ok in (("an ouster_lidar", names.lidar), ("a vectornav_imu", names.imu),
                                     ("a left flir_camera", names.rgb.get("left")),
                                     ("a left event_camera", names.events.get("left"))) if not ok]
    if missing:
        raise OctoError(f"{rig_dir}/rig.yaml: the release needs {', '.join(missing)}; this rig has "
                        f"{sorted((n, s.kind, s.role) for n, s in rig.sensors.items())}")
    return names


def _write_data(path: Path, paths: dict[str, Path], traj: odometry_api.Trajectory, rig: Rig, names: ReleaseNames,
                writer: ShardWriter) -> list[str]:
    """data.h5; returns the sensors with dropouts."""
    decoded, synced = paths["decoded"], paths["synced"]
    tables = synced_api.synced_tables(synced)
    dropouts = [s for s, entry in synced_api.clock_report(synced).get("sensors", {}).items()
                if isinstance(entry, dict) and entry.get("error")]
    assert names.lidar is not None and names.imu is not None
    with h5py.File(path, "w") as f:
        writer.set_info(FILES, calib=data_h5.write_calib(f, rig, names))
        writer.count(FILES, "vectornav_samples", data_h5.write_vectornav(f, synced, names.imu))
        writer.count(FILES, "scans", data_h5.write_ouster(f, decoded, synced, paths["odometry"], traj, rig,
                                                          names.lidar, names.rgb.get("left")))
        for side, sensor in names.rgb.items():
            unmapped = data_h5.write_images(f, decoded, synced, rig, sensor, side)
            writer.count(FILES, f"img_{side}_frames_without_main_time", unmapped)
            if unmapped:
                dropouts.append(sensor)
        if names.gps and f"{names.gps}/fix" in tables:
            writer.count(FILES, "gps_fixes", data_h5.write_gps(f, synced, f"{names.gps}/fix"))
        if names.can and f"{names.can}/signals" in tables:
            writer.set_info(FILES, car=data_h5.write_car(f, synced, f"{names.can}/signals"))
        data_h5.write_ours(f, synced, traj)
    return sorted(set(dropouts))


def _write_events(path: Path, p: ExportParams, paths: dict[str, Path], rig: Rig, names: ReleaseNames,
                  writer: ShardWriter) -> None:
    with h5py.File(path, "w") as f:
        for side, sensor in names.events.items():
            camera = rig.sensors[sensor].camera
            if camera is None:
                raise OctoError(f"{paths['rig']}/rig.yaml: sensors.{sensor} has no camera calibration; the release "
                                "needs its intrinsics")
            counts = events_h5.write_side(f.create_group(f"ev/{side}"), paths["decoded"], paths["synced"], sensor,
                                          camera, p.events_chunk_rows)
            writer.count(FILES, f"ev_{side}_events", counts.written)
            writer.count(FILES, f"ev_{side}_dropped_before_main_zero", counts.before_main_zero)


def _write_ground_truth(paths: dict[str, Path], traj: odometry_api.Trajectory, rig: Rig, names: ReleaseNames,
                        writer: ShardWriter) -> None:
    """The left RGB camera's depth and flow files (released names) and each event camera's (ours)."""
    assert names.lidar is not None
    labelled = gt_api.cameras(paths["ground_truth"])
    index = synced_api.lidar_scan_index(paths["synced"], names.lidar)
    scan_rows = {int(s): i for i, s in enumerate(index.column("scan").to_numpy().tolist())}
    last_t_ns = index.column("last_t_ns").to_numpy()[index.column("n_mapped_columns").to_numpy() > 0]
    scan_period_s = float(np.median(np.diff(last_t_ns))) / 1e9
    body_T_lidar = body_T_sensor(rig, names.lidar)
    files = [(names.rgb["left"], "rgb_left_rect_depth.h5", "flow.h5", "imgl_T_ouster")]
    files += [(s, f"ev_{side}_rect_depth.h5", f"ev_{side}_flow.h5", f"ev{side[0]}_T_ouster")
              for side, s in names.events.items()]
    for sensor, depth_name, flow_name, extrinsic in files:
        if sensor not in labelled:
            writer.warn(f"export: {paths['ground_truth']} has no labels for {sensor}; no {depth_name}")
            continue
        camera = rig.sensors[sensor].camera
        assert camera is not None
        body_T_cam = body_T_sensor(rig, sensor)
        labels = write_depth_and_flow(
            writer.add_file(FILES, depth_name), writer.add_file(FILES, flow_name), paths["ground_truth"], sensor,
            np.linalg.inv(body_T_cam) @ body_T_lidar, scan_rows, lambda t_ns: traj.poses_at(t_ns) @ body_T_lidar,
            (camera.width, camera.height), scan_period_s, extrinsic)
        writer.count(FILES, f"{depth_name.removesuffix('.h5')}_labels", labels)


def _metadata(sequence: str, rig: Rig, paths: dict[str, Path], traj: odometry_api.Trajectory, dropouts: list[str],
              data_path: Path) -> dict:
    lin, _ = traj.velocities_at(traj.t_ns)
    with h5py.File(data_path, "r") as f:
        scan_t = f["ouster/t"][()]
        gps = f["gps/data"][()] if "gps/data" in f else None
    finite = scan_t[np.isfinite(scan_t)]
    duration = float(finite[-1] - finite[0]) if finite.size > 1 else 0.0
    simulated = (paths["rig"].parent / "truth").is_dir()
    return metadata.record(sequence, rig.name, duration, dropouts,
                           metadata.trajectory_summary(traj.t_ns, traj.world_T_body, np.linalg.norm(lin, axis=1)),
                           metadata.gps_bounds(gps), simulated)


def run(params: ExportParams, inputs: StageInputs, out: Path) -> int:
    """Run the stage (see the module docstring). Returns 0."""
    p = params
    check_params(p)
    paths = {k: Path(v) for k, v in inputs.items() if v is not None}
    rig = load_rig(paths["rig"]).rig
    names = _names(rig, paths["rig"])
    sequence = out.resolve().parent.name
    with ShardWriter(out, STAGE_NAME, to_jsonable(p), paths) as writer:
        data_path = writer.add_file(FILES, "data.h5")
        traj = odometry_api.trajectory(paths["odometry"])
        dropouts = _write_data(data_path, paths, traj, rig, names, writer)
        _write_events(writer.add_file(FILES, "events.h5"), p, paths, rig, names, writer)
        _write_ground_truth(paths, traj, rig, names, writer)
        for side, sensor in names.rgb.items():
            shutil.copyfile(decoded_api.video_path(paths["decoded"], sensor), writer.add_file(FILES, f"img_{side}.mp4"))
        record = _metadata(sequence, rig, paths, traj, dropouts, data_path)
        writer.add_file(FILES, "metadata.jsonl").write_text(json.dumps(record, sort_keys=True) + "\n")
        problems = [m for ps in validate_release(writer.path).values() for m in ps]
        if problems:
            raise OctoError(f"octo export {out}: the files do not match schemas/release_schema.yaml ({len(problems)} "
                            f"problems, first: {problems[:5]}); this is a bug in the export, please report it")
        writer.set_info(FILES, sequence=sequence, metadata=record)
    return 0
