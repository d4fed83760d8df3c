"""`octo export` on the seed-11 mini sequence: the release opens with plain h5py + hdf5plugin, matches
schemas/release_schema.yaml, and holds our shards' values in the released units; a rig the release cannot
describe is refused by name."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401  (registers the Blosc2 filter with h5py)
import numpy as np
import pytest

from pipeline.errors import OctoError
from pipeline.release_schema import validate_release
from pipeline.rig_bundle import load_rig
from stages.clock_sync import api as synced_api
from stages.export.params import ExportParams
from stages.export.stage import _names, run
from stages.ground_truth import api as gt_api
from stages.odometry import api as odometry_api


@pytest.fixture(scope="module")
def release(odo_seed11_run: Path, odo_seed11_synced: tuple[Path, Path], odo_default_run: Path,
            gt_seed11_run: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Path]]:
    decoded, synced = odo_seed11_synced
    inputs = {"decoded": decoded, "synced": synced, "odometry": odo_default_run, "ground_truth": gt_seed11_run,
              "rig": odo_seed11_run / "rig"}
    out = tmp_path_factory.mktemp("export") / "seed11" / "release"
    assert run(ExportParams(events_chunk_rows=50_000), inputs, out) == 0
    return out, inputs


def _body_T(rig_dir: Path, name: str) -> np.ndarray:
    return np.asarray(load_rig(rig_dir).rig.sensors[name].body_T_sensor, np.float64).reshape(4, 4)


def test_the_release_matches_the_schema_and_lists_its_files(release: tuple[Path, dict[str, Path]]) -> None:
    out, _ = release
    assert validate_release(out) == {"data.h5": [], "events.h5": [], "rgb_left_rect_depth.h5": [], "flow.h5": []}
    assert {p.name for p in out.iterdir()} >= {"data.h5", "events.h5", "rgb_left_rect_depth.h5", "flow.h5",
                                                 "img_left.mp4", "metadata.jsonl", "_manifest.json",
                                                 "ev_left_rect_depth.h5", "ev_left_flow.h5"}
    record = json.loads((out / "metadata.jsonl").read_text())
    assert record["bag_id"] == "seed11" and record["duration_s"] > 10 and record["distance_m"] > 10
    assert 0 <= record["idle_fraction"] < 0.5 and record["mean_speed_mph"] > 5


def test_the_imus_and_frames_hold_our_values_in_released_units(release: tuple[Path, dict[str, Path]]) -> None:
    out, inputs = release
    synced = inputs["synced"]
    imu = synced_api.read_synced_table(synced, "imu/imu")
    frames = synced_api.read_synced_table(synced, "cam0/frames", ["frame", "t_ns"])
    with h5py.File(out / "data.h5", "r") as f:
        np.testing.assert_array_equal(f["vectornav/t"][()], imu.column("t_ns").to_numpy() / 1e9)
        np.testing.assert_allclose(f["vectornav/ang_vel"][:, 2], imu.column("gyro_z_radps").to_numpy(), rtol=1e-6)
        assert "lidar/imu" not in synced_api.synced_tables(synced)  # the simulator sends no Ouster IMU packets
        assert f["ouster/accel"].shape == (0, 3) and "no Ouster IMU" in f["ouster"].attrs["imu_note"]
        t_img = f["img/left/t"][()]
        np.testing.assert_array_equal(t_img[frames.column("frame").to_numpy()], frames.column("t_ns").to_numpy() / 1e9)
        evl_T_imgl = f["calib/evl_T_imgl"][()]
        rig_dir = inputs["rig"]
        np.testing.assert_allclose(evl_T_imgl, np.linalg.inv(_body_T(rig_dir, "event_camera_0"))
                                   @ _body_T(rig_dir, "cam0"), atol=1e-12)
        traj = odometry_api.trajectory(inputs["odometry"])
        np.testing.assert_allclose(f["ouster/odom/map_T_lidart"][()],
                                   traj.world_T_body @ _body_T(rig_dir, "lidar"), atol=1e-12)
        np.testing.assert_array_equal(f["octo/trajectory/world_T_body"][()], traj.world_T_body)
        assert json.loads(f["octo/clock_qa"][()])["sensors"]
        first = int(np.flatnonzero(np.any(f["ouster/range_pcl"][:, 0] != 0, axis=1))[0])
        scan = int(synced_api.lidar_scan_index(synced, "lidar").column("scan")[first].as_py())
        d = odometry_api.read_deskewed_scan(inputs["odometry"], scan)
        body_T_lidar = _body_T(rig_dir, "lidar")
        want = (d.xyz_body_m.reshape(-1, 3)[d.valid.ravel()].astype(np.float64) - body_T_lidar[:3, 3]) \
            @ body_T_lidar[:3, :3]
        got = f["ouster/range_pcl"][first][:want.shape[0]] / 1000.0
        assert np.max(np.abs(got - want)) <= 1.001e-3  # truncated mm
        assert not f["ouster/range_pcl"][first][want.shape[0]:].any()  # zero-padded


def test_events_are_ours_in_microseconds_with_the_ms_index(release: tuple[Path, dict[str, Path]]) -> None:
    out, inputs = release
    batches = list(synced_api.iter_events_on_main(inputs["decoded"], inputs["synced"], "event_camera_0"))
    t_ns = np.concatenate([b.column("t_ns").to_numpy() for b in batches])
    x = np.concatenate([b.column("x").to_numpy() for b in batches])
    keep = t_ns >= 0
    with h5py.File(out / "events.h5", "r") as f:
        ev = f["ev/left"]
        np.testing.assert_array_equal(ev["t"][()], (t_ns[keep] // 1000).astype(np.uint64))
        np.testing.assert_array_equal(ev["x"][()], x[keep])
        t_us, ms_to_idx = ev["t"][()].astype(np.int64), ev["ms_to_idx"][()].astype(np.int64)
        assert ms_to_idx.size == t_us[-1] // 1000 + 1
        k = np.arange(ms_to_idx.size)
        assert np.all(t_us[ms_to_idx] >= k * 1000)
        inside = ms_to_idx > 0
        assert np.all(t_us[ms_to_idx[inside] - 1] < k[inside] * 1000)
        assert ev.attrs["dropped_before_main_zero"] == int(np.count_nonzero(~keep))


def test_depth_and_flow_are_our_ground_truth(release: tuple[Path, dict[str, Path]]) -> None:
    out, inputs = release
    frames = gt_api.frames_table(inputs["ground_truth"], "cam0").to_pydict()
    with h5py.File(out / "rgb_left_rect_depth.h5", "r") as d, h5py.File(out / "flow.h5", "r") as fl:
        assert d.attrs["n_scans"] == len(frames["frame"]) == d["depth_cm"].shape[0]
        np.testing.assert_array_equal(d["left_img_indices"][()], frames["frame"])
        for i in (0, len(frames["frame"]) // 2):
            f = gt_api.read_frame(inputs["ground_truth"], "cam0", frames["frame"][i])
            np.testing.assert_array_equal(d["depth_cm"][i], gt_api.encode_depth_cm(f.depth_m))
            np.testing.assert_array_equal(fl["flow_uv"][i].transpose(1, 2, 0), gt_api.encode_flow(f.flow_px))
            np.testing.assert_allclose(d["K_rect"][()], f.K)
        assert fl.attrs["flow_scale"] == 8 and fl.attrs["flow_invalid"] == -32768
    events = gt_api.frames_table(inputs["ground_truth"], "event_camera_0").to_pydict()
    with h5py.File(out / "ev_left_rect_depth.h5", "r") as d:  # ours: the event camera's labels, same layout
        f = gt_api.read_frame(inputs["ground_truth"], "event_camera_0", events["frame"][0])
        np.testing.assert_array_equal(d["depth_cm"][0], gt_api.encode_depth_cm(f.depth_m))
        assert "evl_T_ouster" in d and d.attrs["n_scans"] == len(events["frame"])


def test_a_rig_without_what_the_release_needs_is_refused(odo_seed11_run: Path) -> None:
    rig_dir = odo_seed11_run / "rig"
    rig = load_rig(rig_dir).rig
    no_events = dataclasses.replace(rig, sensors={n: s for n, s in rig.sensors.items() if s.kind != "event_camera"})
    with pytest.raises(OctoError, match=r"rig\.yaml: the release needs a left event_camera"):
        _names(no_events, rig_dir)


def test_octo_info_checks_a_release(release: tuple[Path, dict[str, Path]], tmp_path: Path) -> None:
    from click.testing import CliRunner

    from app.cli import octo

    out, _ = release
    ok = CliRunner().invoke(octo, ["info", str(out)])
    assert ok.exit_code == 0 and "data.h5: ok" in ok.output and "events.h5: ok" in ok.output
    broken = tmp_path / "release"
    broken.mkdir()
    (broken / "events.h5").write_bytes((out / "events.h5").read_bytes())
    with h5py.File(broken / "data.h5", "w") as f:
        f["vectornav/t"] = np.zeros(3, np.float32)
    bad = CliRunner().invoke(octo, ["info", str(broken)])
    assert bad.exit_code == 1 and "vectornav/t" in bad.output and "float32" in bad.output
