"""clock_sync stage on the decoded mini recording (spurious edges + missed PPS): accuracy against truth, faults
in the report, outputs and manifest."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.shards import open_shards
from schemas.rig import load_rig
from stages.clock_sync.clock_store import load_clock, main_clock
from stages.clock_sync.events_on_main import iter_events_on_main
from stages.clock_sync.stage import REPORT_FILE

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000


@pytest.fixture(scope="module")
def mini(mini_run: Path, mini_decoded: Path, mini_synced: Path, truth_of):
    return mini_run, open_shards(mini_decoded), open_shards(mini_synced), truth_of(mini_run)


def _col(table, name):
    return table.column(name).to_numpy(zero_copy_only=False)


def test_event_cd_and_trigger_times(mini):
    _, dec, syn, truth = mini
    clock = main_clock(syn, "event_camera_0")
    cd = truth.table("event_camera_0/cd")
    m = clock.map(cd["t_us"] * 1000)
    assert m.ok.all()
    rms = truth.rms_us(m.t_ns - cd["t_ns"])
    print(f"event_camera_0 CD: RMS {rms:.2f} us over {cd['t_ns'].size} truth events")
    assert rms <= 20.0
    # the decoded stream read through the API: every clean event, on the clock truth gives its sensor time
    n = 0
    errs = []
    for batch in iter_events_on_main(dec, syn, "event_camera_0"):
        t_us = _col(batch, "t_us")
        errs.append(_col(batch, "t_ns")[::50] - truth.to_main("event_camera_0", t_us[::50] * 1000 + 500))
        n += batch.num_rows
    assert n == dec.streams["event_camera_0/cd"]["rows"]
    assert truth.rms_us(np.concatenate(errs)) <= 20.0
    trig = syn.read_table("event_camera_0/trigger")
    tt = truth.table("event_camera_0/trigger")
    j = truth.match(tt["t_us"] * 4 + tt["edge"], _col(trig, "t_us") * 4 + _col(trig, "edge"))
    assert truth.rms_us(_col(trig, "t_ns") - tt["t_ns"][j]) <= 20.0


def test_lidar_column_times_and_lock(mini):
    run, dec, syn, truth = mini
    lock = json.loads((run / "truth" / "clocks" / "lidar_locked.json").read_text())
    index = syn.read_table("lidar/index")
    errs, n_pre, n_unmapped_post = [], 0, 0
    for scan, frame_id in zip(_col(index, "scan"), _col(index, "frame_id"), strict=True):
        got = syn.npz("lidar/scans", f"scan_{scan:06d}")
        raw = dec.npz("lidar/scans", f"scan_{scan:06d}")
        with np.load(run / "truth" / "lidar" / "scans" / f"scan_{frame_id:06d}.npz") as t:
            true_t = t["column_t_ns"][raw["measurement_id"]]
        valid = (raw["status"] & 1) > 0
        pre = valid & (true_t < lock["lock_t_ns"])
        mapped = got["t_ns"] >= 0
        n_pre += int(pre.sum())
        n_unmapped_post += int((valid & ~pre & ~mapped).sum())
        assert not (pre & mapped).any(), "a free-running (pre-lock) column was mapped"
        errs.append((got["t_ns"] - true_t)[mapped])
    err = np.concatenate(errs)
    print(f"lidar columns: RMS {truth.rms_us(err):.2f} us, max {np.abs(err).max() / 1e3:.1f} us, "
          f"{n_pre} pre-lock columns left unmapped")
    assert n_pre > 0 and n_unmapped_post == 0
    assert truth.rms_us(err) <= 50.0
    assert np.abs(err).max() <= 150_000
    first = _col(index, "first_t_ns")
    assert np.all(first[first >= 0] <= _col(index, "last_t_ns")[first >= 0])


def test_imu_samples_and_rgb_frames(mini):
    _, dec, syn, truth = mini
    imu = syn.read_table("imu/imu")
    assert imu.num_rows == dec.streams["imu/imu"]["rows"]
    ti = truth.table("imu")
    j = truth.match(ti["t_dev_ns"], _col(imu, "t_dev_ns"))
    rms_imu = truth.rms_us(_col(imu, "t_ns") - ti["t_ns"][j])
    frames = syn.read_table("cam0/frames")
    tf = truth.table("cam0/frames")
    k = truth.match(tf["camera_time_ns"], _col(frames, "camera_time_ns"))
    rms_mid = truth.rms_us(_col(frames, "t_ns") - tf["t_mid_ns"][k])
    start = _col(frames, "t_ns") - _col(frames, "exposure_time_us") * 500
    rms_start = truth.rms_us(start - tf["t_trigger_ns"][k])
    print(f"imu RMS {rms_imu:.2f} us; cam0 frames RMS {rms_mid:.2f} us (mid-exposure), {rms_start:.2f} us (start)")
    assert rms_imu <= 100.0
    assert rms_mid <= 200.0 and rms_start <= 200.0
    assert frames.num_rows == dec.streams["cam0/frames"]["rows"]


def test_host_clock_streams(mini):
    _, _, syn, truth = mini
    gps = syn.read_table("gps/fix")
    tg = truth.table("gps")
    t = _col(gps, "t_ns")
    err_gps = t - truth.nearest(tg["t_ns"][tg["recorded"]], t)
    can = syn.read_table("can/frames")
    tc = truth.table("can")
    errs = []
    for fid in np.unique(_col(can, "id")):
        t = _col(can, "t_ns")[_col(can, "id") == fid]
        errs.append(t - truth.nearest(tc["t_ns"][tc["frame_id"] == fid], t))
    err_can = np.concatenate(errs)
    med_gps, med_can = np.median(np.abs(err_gps)) / NS_PER_MS, np.median(np.abs(err_can)) / NS_PER_MS
    print(f"host clock: GPS median |error| {med_gps:.2f} ms, CAN {med_can:.2f} ms")
    assert med_gps <= 5.0 and med_can <= 5.0
    assert syn.read_table("can/signals").num_rows == syn.streams["can/signals"]["rows"]


def test_no_pulse_on_a_wrong_second(mini):
    run, _, syn, truth = mini
    rig = load_rig(run / "rig").rig
    pulses = truth.table("pulses")
    for sensor in ("event_camera_0", "cam0", "imu"):
        clock = syn.read_table(f"clock/{sensor}")
        sec = _col(clock, "second")
        true_main = truth.to_main(sensor, _col(clock, "t_dev_ns"))
        assert np.abs(true_main - sec * NS_PER_S).max() < 2 * NS_PER_MS, sensor
        line = rig.sensors[sensor].sync.line
        real = pulses["second"][(pulses["line"] == line) & (pulses["k"] != -2)]
        assert np.isin(sec, real).all(), f"{sensor}: a pulse assigned to a second without a PPS"
    lock = json.loads((run / "truth" / "clocks" / "lidar_locked.json").read_text())
    lidar = syn.read_table("clock/lidar")
    c = (_col(lidar, "t_dev_ns") - _col(lidar, "t_ns")) // NS_PER_S
    assert np.all(c == lock["second_offset"])


def test_report_shows_the_injected_faults(mini):
    run, _, syn, truth = mini
    rep = json.loads((syn.directory / REPORT_FILE).read_text())
    faults = truth.faults()
    missed = faults["missed_pps"]["seconds"]
    spurious = faults["spurious_edges"]
    assert rep["errors"] == []
    s = rep["sensors"]
    for sensor in ("event_camera_0", "cam0", "imu"):
        assert s[sensor]["status"] == "ok"
        assert s[sensor]["missed_seconds"] == missed, sensor
        assert s[sensor]["pulses_used"] + s[sensor]["n_missed_seconds"] == s[sensor]["seconds"][1] - s[sensor][
            "seconds"][0] + 1
    assert s["event_camera_0"]["rejected"] == {"bad_code": len(spurious["EVENT"])}  # 1 ms widths
    assert s["imu"]["rejected"] == {"off_grid": len(spurious["IMU"])}
    # FLIR: a spurious RGB_1HZ pulse is seen only when a frame's exposure ends inside it (rising Line2 bit);
    # the code edge of second 0 has no observed first edge (frame 0 has no previous state): also off grid
    frames = truth.table("cam0/frames")
    end = frames["camera_time_ns"]  # order only
    bit = (frames["line_status"] >> 2) & 1
    t_end = frames["t_trigger_ns"] + frames["exposure_us"] * 1000
    rises = np.flatnonzero((bit[1:] == 1) & (bit[:-1] == 0)) + 1
    sp = np.asarray(spurious["RGB_1HZ"])
    caught = sum(bool(np.any((t_end[i] >= sp) & (t_end[i] < sp + NS_PER_MS))) for i in rises)
    assert end.size == t_end.size
    assert s["cam0"]["rejected"] == {"off_grid": caught + 1}
    assert s["lidar"]["extraction"]["second_offset"] == json.loads(
        (run / "truth" / "clocks" / "lidar_locked.json").read_text())["second_offset"]
    for sensor in ("event_camera_0", "cam0", "imu", "lidar"):
        assert rep["sensors"][sensor]["residual_rms_ns"] < 50_000
    assert rep["host"]["status"] == "ok" and rep["host"]["reference"] == "imu"
    assert s["gps"] == {"status": "ok", "kind": "host", "clock": "host"}


def test_outputs_manifest_and_figures(mini):
    _, dec, syn, _ = mini
    for sensor in ("event_camera_0", "cam0", "imu", "lidar", "host"):
        fit = load_clock(syn, sensor)
        assert fit.t_ns.size == syn.streams[f"clock/{sensor}"]["rows"]
        png = syn.file("qa", f"{sensor}.png")
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    expected = {s for s, r in dec.streams.items()
                if r["kind"] == "parquet" and "/quarantine/" not in s and s != "event_camera_0/cd"}
    synced = {s for s, r in syn.streams.items() if r["kind"] == "parquet" and not s.startswith("clock/")}
    assert expected <= synced
    qa = syn.manifest["qa"]
    assert qa["events"]["event_camera_0"]["strategy"] == "on_read"
    assert qa["events"]["event_camera_0"]["events"] == dec.streams["event_camera_0/cd"]["rows"]
    assert qa["events"]["event_camera_0"]["unmapped_events"] == 0
    assert set(qa["skipped_streams"]) == {s for s in dec.streams if "/quarantine/" in s}
    meta = syn.streams["cam0/meta"]["info"]
    assert meta["clock"] == "cam0" and meta["unmapped_rows"] == 0 and "mid-exposure" in meta["t_ns_from"]
    assert syn.streams["gps/fix"]["info"]["clock"] == "host"
    assert syn.manifest["warnings"] == []
