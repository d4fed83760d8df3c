"""clock_sync stage on the decoded mini recording (spurious edges + missed PPS): accuracy against truth, faults
in the report, outputs and manifest, read through the stage's read API (`stages.clock_sync.api`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.rig_bundle import load_rig
from pipeline.shards import open_shards
from schemas.units import NS_PER_MS, NS_PER_S
from stages.clock_sync import api


@pytest.fixture(scope="module")
def mini(mini_run: Path, mini_decoded: Path, mini_synced: Path, truth_of):
    return mini_run, open_shards(mini_decoded), api.open_synced(mini_synced), truth_of(mini_run)


def _col(table, name):
    return table.column(name).to_numpy(zero_copy_only=False)


def test_event_cd_and_trigger_times(mini):
    _, dec, syn, truth = mini
    clock = api.clock(syn, "event_camera_0")
    cd = truth.table("event_camera_0/cd")
    m = clock.map(cd["t_us"] * 1000)
    assert m.ok.all()
    rms = truth.rms_us(m.t_ns - cd["t_ns"])
    print(f"event_camera_0 CD: RMS {rms:.2f} us over {cd['t_ns'].size} truth events")
    assert rms <= 20.0
    # the decoded stream read through the API: every clean event, on the clock truth gives its sensor time
    n = 0
    errs = []
    for batch in api.iter_events_on_main(dec, syn, "event_camera_0"):
        t_us = _col(batch, "t_us")
        errs.append(_col(batch, "t_ns")[::50] - truth.to_main("event_camera_0", t_us[::50] * 1000 + 500))
        n += batch.num_rows
    assert n == dec.streams["event_camera_0/cd"]["rows"]
    assert truth.rms_us(np.concatenate(errs)) <= 20.0
    trig = api.read_synced_table(syn, "event_camera_0/trigger")
    tt = truth.table("event_camera_0/trigger")
    j = truth.match(tt["t_us"] * 4 + tt["edge"], _col(trig, "t_us") * 4 + _col(trig, "edge"))
    assert truth.rms_us(_col(trig, "t_ns") - tt["t_ns"][j]) <= 20.0


# Pre-lock columns (before the Ouster's first sync pulse): the error is the lock pulse's detection jitter (Ouster
# sync input 10 us, 1 sigma; the lock re-labels the oscillator at the *detected* pulse, one sample, so it is
# nearly the same for every pre-lock column: bounded at 4 sigma) plus the oscillator rate's error over the
# pre-lock span (the rate is measured over the ~11 post-lock pulse seconds to ~1-2 ppm; 5 ppm allowed) --
# without that rate the skew alone (30 ppm here, up to 100 ppm) would cost 90 us at 3 s.
PRE_LOCK_JITTER_US = 10.0
PRE_LOCK_RATE_PPM = 5.0


def test_lidar_column_times_and_lock(mini):
    run, dec, syn, truth = mini
    lock = json.loads((run / "truth" / "clocks" / "lidar_locked.json").read_text())
    index = api.lidar_scan_index(syn, "lidar")
    frame_of = dict(zip(_col(index, "scan").tolist(), _col(index, "frame_id").tolist(), strict=True))
    errs, pre_errs, n_pre, n_unmapped, n_scans, spans = [], [], 0, 0, 0, []
    for row, got in enumerate(api.iter_lidar_column_times(syn, "lidar")):
        raw = dec.npz("lidar/scans", f"scan_{got.scan:06d}")
        with np.load(run / "truth" / "lidar" / "scans" / f"scan_{frame_of[got.scan]:06d}.npz") as t:
            true_t = t["column_t_ns"][raw["measurement_id"]]
        valid = (raw["status"] & 1) > 0
        pre = valid & (true_t < lock["lock_t_ns"])
        n_pre += int(pre.sum())
        n_unmapped += int((valid & ~got.mapped).sum())
        assert int(got.mapped.sum()) == int(_col(index, "n_mapped_columns")[row])
        n_scans += 1
        np.testing.assert_array_equal(got.pre_lock, pre)  # exactly the free-running columns are flagged
        assert (got.extrapolated[pre]).all()
        assert bool(_col(index, "pre_lock")[row]) == bool(pre.any())
        assert int(_col(index, "n_pre_lock_columns")[row]) == int(pre.sum())
        post = got.mapped & ~got.pre_lock
        errs.append((got.t_ns - true_t)[post])
        pre_errs.append((got.t_ns - true_t)[pre])
        spans.append(lock["lock_t_ns"] - true_t[pre])
    assert n_scans == index.num_rows
    err, pre_err = np.concatenate(errs), np.concatenate(pre_errs)
    span_s = float(np.concatenate(spans).max()) / NS_PER_S
    print(f"lidar columns: RMS {truth.rms_us(err):.2f} us, max {np.abs(err).max() / 1e3:.1f} us; {n_pre} pre-lock "
          f"columns ({int(_col(index, 'pre_lock').sum())} scans, {span_s:.2f} s before the lock): RMS "
          f"{truth.rms_us(pre_err):.2f} us, max {np.abs(pre_err).max() / 1e3:.1f} us")
    assert n_pre > 20_000 and n_unmapped == 0, "every valid column of every scan has a main time"
    assert truth.rms_us(err) <= 50.0
    assert np.abs(err).max() <= 150_000
    bound_us = 4 * PRE_LOCK_JITTER_US + PRE_LOCK_RATE_PPM * span_s
    assert np.abs(pre_err).max() / 1e3 <= bound_us
    assert truth.rms_us(pre_err) <= 4 * PRE_LOCK_JITTER_US
    first, last = _col(index, "first_t_ns"), _col(index, "last_t_ns")
    assert (_col(index, "n_mapped_columns") > 0).all() and np.all(first <= last)
    assert (first[_col(index, "pre_lock")] < 0).all(), "pre-lock scans lie before main second 0"
    # the map and its estimated error are reported, the measured error is in qa.accuracy
    entry = api.clock_report(syn)["sensors"]["lidar"]
    info = entry["pre_lock"]
    assert info["mapped_columns"] == n_pre and info["grid_residual_rms_ns"] < 10
    knots = truth.table("clocks/lidar")  # the oscillator's true rate around the lock (ppm)
    near = np.abs(knots["t_ns"] - lock["lock_t_ns"]) <= 3 * NS_PER_S
    d, t = knots["t_dev_ns"][near], knots["t_ns"][near]
    true_ppm = ((d[-1] - d[0]) / (t[-1] - t[0]) - 1) * 1e6
    assert info["oscillator_rate_ppm"] == pytest.approx(true_ppm, abs=PRE_LOCK_RATE_PPM)
    assert 0 < info["estimated_error_rms_us"] <= 3 * PRE_LOCK_JITTER_US
    assert truth.rms_us(pre_err) <= 3 * info["estimated_error_rms_us"]  # the estimate is 1 sigma
    assert entry["accuracy"]["pre_lock"]["columns"] == n_pre
    qa = syn.manifest["qa"]["accuracy"]
    assert qa["lidar pre-lock column time RMS error (us)"] == pytest.approx(truth.rms_us(pre_err), abs=0.01)
    assert syn.manifest["streams"]["lidar/scans"]["info"]["pre_lock"]["scans"] == int(_col(index, "pre_lock").sum())


def test_imu_samples_and_rgb_frames(mini):
    _, dec, syn, truth = mini
    imu = api.read_synced_table(syn, "imu/imu")
    assert imu.num_rows == dec.streams["imu/imu"]["rows"]
    ti = truth.table("imu")
    j = truth.match(ti["t_dev_ns"], _col(imu, "t_dev_ns"))
    rms_imu = truth.rms_us(_col(imu, "t_ns") - ti["t_ns"][j])
    frames = api.read_synced_table(syn, "cam0/frames")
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
    gps = api.read_synced_table(syn, "gps/fix")
    tg = truth.table("gps")
    t = _col(gps, "t_ns")
    err_gps = t - truth.nearest(tg["t_ns"][tg["recorded"]], t)
    can = api.read_synced_table(syn, "can/frames")
    tc = truth.table("can")
    errs = []
    for fid in np.unique(_col(can, "id")):
        t = _col(can, "t_ns")[_col(can, "id") == fid]
        errs.append(t - truth.nearest(tc["t_ns"][tc["frame_id"] == fid], t))
    err_can = np.concatenate(errs)
    med_gps, med_can = np.median(np.abs(err_gps)) / NS_PER_MS, np.median(np.abs(err_can)) / NS_PER_MS
    print(f"host clock: GPS median |error| {med_gps:.2f} ms, CAN {med_can:.2f} ms")
    assert med_gps <= 5.0 and med_can <= 5.0
    assert api.read_synced_table(syn, "can/signals").num_rows == syn.streams["can/signals"]["rows"]


def test_no_pulse_on_a_wrong_second(mini):
    run, _, syn, truth = mini
    rig = load_rig(run / "rig").rig
    pulses = truth.table("pulses")
    for sensor in ("event_camera_0", "cam0", "imu"):
        fit = api.clock_fit(syn, sensor)
        sec = fit.t_ns // NS_PER_S
        true_main = truth.to_main(sensor, fit.t_dev_ns)
        assert np.abs(true_main - sec * NS_PER_S).max() < 2 * NS_PER_MS, sensor
        line = rig.sensors[sensor].sync.line
        real = pulses["second"][(pulses["line"] == line) & (pulses["k"] != -2)]
        assert np.isin(sec, real).all(), f"{sensor}: a pulse assigned to a second without a PPS"
    lock = json.loads((run / "truth" / "clocks" / "lidar_locked.json").read_text())
    lidar = api.clock_fit(syn, "lidar")
    c = (lidar.t_dev_ns - lidar.t_ns) // NS_PER_S
    assert np.all(c == lock["second_offset"])


def test_report_shows_the_injected_faults(mini):
    run, _, syn, truth = mini
    rep = api.clock_report(syn)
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
    assert api.synced_clocks(syn) == ["cam0", "event_camera_0", "host", "imu", "lidar"]
    for sensor in api.synced_clocks(syn):
        fit = api.clock_fit(syn, sensor)
        assert fit.t_ns.size == syn.streams[f"clock/{sensor}"]["rows"]
        png = syn.file("qa", f"{sensor}.png")
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    figures = syn.manifest["qa"]["figures"]
    assert sorted(figures.values()) == [f"qa/{s}.png" for s in api.synced_clocks(syn)]
    assert all((syn.directory / path).is_file() for path in figures.values())
    expected = {s for s, r in dec.streams.items()
                if r["kind"] == "parquet" and "/quarantine/" not in s and s != "event_camera_0/cd"}
    synced = set(api.synced_tables(syn))
    assert expected <= synced and not any(s.startswith("clock/") for s in synced)
    qa = syn.manifest["qa"]
    assert qa["events"]["event_camera_0"]["strategy"] == "on_read"
    assert qa["events"]["event_camera_0"]["events"] == dec.streams["event_camera_0/cd"]["rows"]
    assert qa["events"]["event_camera_0"]["unmapped_events"] == 0
    assert set(qa["skipped_streams"]) == {s for s in dec.streams if "/quarantine/" in s}
    meta = syn.streams["cam0/meta"]["info"]
    assert meta["clock"] == "cam0" and meta["unmapped_rows"] == 0 and "mid-exposure" in meta["t_ns_from"]
    assert syn.streams["gps/fix"]["info"]["clock"] == "host"
    assert syn.manifest["warnings"] == []


def test_accuracy_against_truth_in_report_and_manifest(mini):
    _, _, syn, truth = mini
    rep = api.clock_report(syn)
    acc = syn.manifest["qa"]["accuracy"]
    bounds_us = {"event_camera_0": 20.0, "cam0": 200.0, "imu": 100.0, "lidar": 50.0, "host": 5_000.0}
    assert set(acc) == ({f"{s} clock {m} error (us)" for s in bounds_us for m in ("RMS", "max")}
                        | {f"lidar pre-lock column time {m} error (us)" for m in ("RMS", "max")})
    for sensor, bound in bounds_us.items():
        entry = rep["host"]["accuracy"] if sensor == "host" else rep["sensors"][sensor]["accuracy"]
        print(f"{sensor}: clock RMS {entry['rms_us']:.3f} us, max {entry['max_abs_us']:.3f} us "
              f"(in the pulse span RMS {entry['in_span_rms_us']:.3f} us) over {entry['samples']} samples")
        assert acc[f"{sensor} clock RMS error (us)"] == entry["rms_us"] <= bound
        assert entry["max_abs_us"] <= 4 * bound and entry["unmapped_samples"] == 0 and entry["samples"] > 1000
    # the score is the true error of the map: event clock at the truth CD event times, as above
    clock = api.clock(syn, "event_camera_0")
    t = np.arange(0, 11 * NS_PER_S, 10 * NS_PER_MS)
    err = clock.map(truth.to_device("event_camera_0", t)).t_ns - t
    assert rep["sensors"]["event_camera_0"]["accuracy"]["in_span_rms_us"] == pytest.approx(truth.rms_us(err), abs=0.5)
