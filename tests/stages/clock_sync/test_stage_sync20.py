"""clock_sync stage on a 20-minute trigger-only `sync` recording (spurious edges, missed PPS at 8 and 258 s):
mapped-time accuracy against the truth clocks, no pulse on a wrong second, the faults in the report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.rig_bundle import load_rig
from pipeline.shards import open_shards
from schemas.units import NS_PER_MS, NS_PER_S
from stages.clock_sync import api

PPS_SENSORS = ("imu", "cam0", "cam1")
EVENT_CAMERAS = ("event_camera_0", "event_camera_1")
pytestmark = pytest.mark.slow  # the 20-minute simulation takes minutes (its trajectory truth dominates)


@pytest.fixture(scope="module")
def sync20(sync20_run: Path, sync20_synced: tuple[Path, Path], truth_of):
    decoded, synced = sync20_synced
    syn = api.open_synced(synced)
    return sync20_run, open_shards(decoded), syn, truth_of(sync20_run), api.clock_report(syn)


def _col(table, name):
    return table.column(name).to_numpy(zero_copy_only=False)


def test_every_sensor_synced(sync20):
    *_, rep = sync20
    assert rep["errors"] == []
    assert set(EVENT_CAMERAS) <= set(rep["sensors"])
    for sensor, entry in rep["sensors"].items():
        assert entry["status"] == "ok", sensor


def test_imu_and_flir_frames(sync20):
    _, dec, syn, truth, _ = sync20
    imu = syn.read_table("imu/imu")
    ti = truth.table("imu")
    j = truth.match(ti["t_dev_ns"], _col(imu, "t_dev_ns"))
    rms = truth.rms_us(_col(imu, "t_ns") - ti["t_ns"][j])
    print(f"imu: RMS {rms:.2f} us over {imu.num_rows} samples")
    assert rms <= 100.0 and imu.num_rows == dec.streams["imu/imu"]["rows"]
    for cam in ("cam0", "cam1"):
        meta = syn.read_table(f"{cam}/meta")
        tf = truth.table(f"{cam}/frames")
        k = truth.match(tf["camera_time_ns"], _col(meta, "camera_time_ns"))
        rms = truth.rms_us(_col(meta, "t_ns") - tf["t_mid_ns"][k])
        print(f"{cam}: RMS {rms:.2f} us over {meta.num_rows} frames (mid-exposure)")
        assert rms <= 200.0 and meta.num_rows == tf["frame"].size


def test_event_triggers(sync20):
    _, _, syn, truth, rep = sync20
    for cam in EVENT_CAMERAS:
        trig = syn.read_table(f"{cam}/trigger")
        tt = truth.table(f"{cam}/trigger")
        j = truth.match(tt["t_us"] * 4 + tt["edge"], _col(trig, "t_us") * 4 + _col(trig, "edge"))
        rms = truth.rms_us(_col(trig, "t_ns") - tt["t_ns"][j])
        print(f"{cam}: trigger RMS {rms:.2f} us over {trig.num_rows} edges")
        assert rms <= 20.0
        assert trig.num_rows == tt["t_ns"].size  # every trigger edge decoded clean and mapped
        clock = syn.read_table(f"clock/{cam}")
        err = truth.to_main(cam, _col(clock, "t_dev_ns")) - _col(clock, "second") * NS_PER_S
        assert np.abs(err).max() < 2 * NS_PER_MS
        assert rep["sensors"][cam]["missed_seconds"] == [8, 258]
        assert rep["sensors"][cam]["rejected"] == {"bad_code": 3}


def test_host_clock_streams(sync20):
    _, _, syn, truth, _ = sync20
    gps = syn.read_table("gps/fix")
    tg = truth.table("gps")
    t = _col(gps, "t_ns")
    med_gps = np.median(np.abs(t - truth.nearest(tg["t_ns"], t))) / NS_PER_MS
    can = syn.read_table("can/frames")
    tc = truth.table("can")
    errs = [(_col(can, "t_ns")[_col(can, "id") == f]) - truth.nearest(
        tc["t_ns"][tc["frame_id"] == f], _col(can, "t_ns")[_col(can, "id") == f]) for f in np.unique(_col(can, "id"))]
    med_can = np.median(np.abs(np.concatenate(errs))) / NS_PER_MS
    print(f"host clock over 20 min: GPS median |error| {med_gps:.2f} ms, CAN {med_can:.2f} ms")
    assert med_gps <= 5.0 and med_can <= 5.0


def test_no_pulse_on_a_wrong_second(sync20):
    run, _, syn, truth, _ = sync20
    rig = load_rig(run / "rig").rig
    pulses = truth.table("pulses")
    for sensor in PPS_SENSORS:
        clock = syn.read_table(f"clock/{sensor}")
        sec = _col(clock, "second")
        err = truth.to_main(sensor, _col(clock, "t_dev_ns")) - sec * NS_PER_S
        assert np.abs(err).max() < 2 * NS_PER_MS, sensor
        line = rig.sensors[sensor].sync.line
        real = np.unique(pulses["second"][(pulses["line"] == line) & (pulses["k"] != -2)])
        assert np.isin(sec, real).all(), f"{sensor}: a pulse assigned to a second without a PPS"
        last = int(real.max())
        # every real PPS inside the span is used (FLIR: the first frame has no previous state, second 0 lost)
        assert sec.size >= np.count_nonzero((real >= sec[0]) & (real <= last)) - 1, sensor


def test_report_shows_the_injected_faults(sync20):
    run, _, _, truth, rep = sync20
    faults = truth.faults()
    missed = faults["missed_pps"]["seconds"]
    assert missed == [8, 258]
    s = rep["sensors"]
    for sensor in PPS_SENSORS:
        assert s[sensor]["missed_seconds"] == missed, sensor
        assert s[sensor]["seconds"][1] >= 1195
    spurious = faults["spurious_edges"]
    assert s["imu"]["rejected"] == {"off_grid": len(spurious["IMU"])}
    lock = json.loads((run / "truth" / "clocks" / "lidar_locked.json").read_text())
    assert s["lidar"]["extraction"]["second_offset"] == lock["second_offset"]
    for sensor in PPS_SENSORS:
        assert abs(s[sensor]["drift_ppm"] - _true_drift_ppm(truth, sensor, s[sensor]["seconds"])) < 0.5, sensor


def _true_drift_ppm(truth, sensor: str, seconds: list[int]) -> float:
    """Mean rate error (ppm) of a device clock over main seconds [first, last], from its truth knots."""
    t = np.array(seconds, dtype=np.int64) * NS_PER_S
    d = truth.to_device(sensor, t)
    return float(((d[1] - d[0]) - (t[1] - t[0])) / (t[1] - t[0]) * 1e6)


def test_accuracy_over_20_minutes(sync20):
    *_, syn, _, rep = sync20
    acc = syn.manifest["qa"]["accuracy"]
    for sensor, bound_us in {"imu": 100.0, "cam0": 200.0, "cam1": 200.0, "lidar": 50.0,
                             "event_camera_0": 20.0, "event_camera_1": 20.0}.items():
        entry = rep["sensors"][sensor]["accuracy"]
        print(f"{sensor}: clock RMS {entry['rms_us']:.3f} us, max {entry['max_abs_us']:.3f} us over 20 min")
        assert acc[f"{sensor} clock RMS error (us)"] == entry["rms_us"] <= bound_us
        assert entry["unmapped_samples"] == 0
