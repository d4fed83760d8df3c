"""A sensor that cannot be synced gets an error entry (report and manifest) while the others are synced."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from pipeline.errors import ConfigError, ShardError
from pipeline.shards import open_shards
from stages.clock_sync import api
from stages.clock_sync.config import ClockSyncParams, CodedPpsParams
from tests.helpers.stage_runs import clock_sync


@pytest.fixture(scope="module")
def broken(mini_run: Path, mini_decoded: Path, tmp_path_factory: pytest.TempPathFactory):
    """mini synced with min_pulses=11 (cam0 has 10) and a rig event camera whose topic is not in the bag."""
    tmp = tmp_path_factory.mktemp("broken")
    rig = tmp / "rig"
    shutil.copytree(mini_run / "rig", rig)
    doc = yaml.safe_load((rig / "rig.yaml").read_text())
    extra = dict(doc["sensors"]["event_camera_0"], topic="/event_camera_9/events")
    doc["sensors"]["event_camera_9"] = extra
    (rig / "rig.yaml").write_text(yaml.safe_dump(doc))
    params = ClockSyncParams(min_pulses=11, qa_figures=False)
    status = clock_sync(mini_decoded, rig, tmp / "synced", replace(params, strict=True))
    lenient = clock_sync(mini_decoded, rig, tmp / "synced_lenient", params)
    return status, lenient, open_shards(tmp / "synced")


def test_too_few_pulses_and_missing_stream_are_error_entries(broken):
    status, lenient, syn = broken
    assert status == 1 and lenient == 0
    rep = api.clock_report(syn)
    cam = rep["sensors"]["cam0"]
    assert cam["status"] == "error" and "10 pulses assigned a main second, need >= 11" in cam["error"]
    ev9 = rep["sensors"]["event_camera_9"]
    assert ev9["status"] == "error" and "no decoded stream 'event_camera_9/trigger'" in ev9["error"]
    assert len(rep["errors"]) == 2
    warnings = syn.manifest["warnings"]
    assert any("'cam0' not synced" in w for w in warnings) and any("'event_camera_9'" in w for w in warnings)
    assert syn.manifest["qa"]["sensors"]["cam0"]["status"] == "error"
    # the others are synced; cam0's streams are left out with the reason
    for sensor in ("event_camera_0", "imu", "lidar", "gps", "can"):
        assert rep["sensors"][sensor]["status"] == "ok", sensor
    assert "imu/imu" in syn.streams and "event_camera_0/trigger" in syn.streams
    assert "cam0/meta" not in syn.streams and "cam0/frames" not in syn.streams
    assert syn.manifest["qa"]["skipped_streams"]["cam0/meta"] == "sensor 'cam0' not synced"
    with pytest.raises(ShardError, match="no clock for sensor 'cam0'"):
        api.clock(syn, "cam0")


def test_without_the_imu_the_host_clock_streams_are_errors_too(mini_run: Path, mini_decoded: Path, tmp_path: Path):
    # min_pulses=12: the IMU (11 pulses) fails, so there is no host clock for GPS and CAN; the Ouster (12
    # pulses implied by its polls) is still synced, without coarse host times
    assert clock_sync(mini_decoded, mini_run, tmp_path / "s", ClockSyncParams(min_pulses=12, qa_figures=False)) == 0
    syn = open_shards(tmp_path / "s")
    rep = api.clock_report(syn)
    assert rep["host"]["status"] == "error" and "reference VectorNav 'imu' failed" in rep["host"]["error"]
    for sensor in ("gps", "can"):
        assert "host clock, which was not fitted" in rep["sensors"][sensor]["error"]
    assert rep["sensors"]["lidar"]["status"] == "ok"
    assert rep["sensors"]["lidar"]["extraction"]["coarse_times"] is False
    assert "lidar/time_status" not in syn.streams  # mapped by its host stamps
    assert syn.manifest["qa"]["skipped_streams"]["lidar/time_status"] == "clock 'host' not fitted"
    assert "lidar/scans" in syn.streams and "gps/fix" not in syn.streams


def test_missing_inputs_and_ambiguous_tolerances_are_config_errors(mini_run: Path, mini_decoded: Path,
                                                                   tmp_path: Path):
    from stages.clock_sync.stage import run

    with pytest.raises(ConfigError, match="--rig"):
        run(ClockSyncParams(), {"decoded": mini_decoded, "rig": None}, tmp_path / "a")
    # a width tolerance of half the protocol's 10 ms width step would let two codes overlap
    bad = ClockSyncParams(coded_pps=CodedPpsParams(width_tol_ns=5_000_000))
    with pytest.raises(ConfigError, match=r"rig\.yaml: coded_pps\.width_tol_ns=5000000"):
        clock_sync(mini_decoded, mini_run, tmp_path / "b", bad)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_an_ouster_that_never_locks_is_a_clear_error(tmp_path: Path):
    """SYNC_PULSE_IN unplugged (fault `lidar_sync_unplugged`): every timestamp is free-running and no poll says
    locked, so there is no lock to carry the column clock across: the LiDAR is an error entry (report and manifest
    warning) naming the cause, its streams are left out, the other sensors are synced."""
    from stages.simulate.presets import get_preset
    from stages.simulate.run import simulate
    from tests.helpers.stage_runs import decode_run

    run = tmp_path / "run"
    simulate(get_preset("mini", 14.0).with_camera_pixels(False), 0, ("lidar_sync_unplugged",), run)
    decoded = decode_run(run, tmp_path / "decoded")
    params = ClockSyncParams(qa_figures=False)
    assert clock_sync(decoded, run, tmp_path / "synced", params, run / "truth") == 0
    assert clock_sync(decoded, run, tmp_path / "strict", replace(params, strict=True)) == 1
    syn = open_shards(tmp_path / "synced")
    rep = api.clock_report(syn)
    lidar = rep["sensors"]["lidar"]
    assert lidar["status"] == "error" and "never locked to a SYNC_PULSE_IN pulse" in lidar["error"]
    assert any("'lidar' not synced" in w and "never locked" in w for w in syn.manifest["warnings"])
    assert syn.manifest["qa"]["skipped_streams"]["lidar/scans"] == "sensor 'lidar' not synced"
    for sensor in ("imu", "cam0", "event_camera_0"):
        assert rep["sensors"][sensor]["status"] == "ok", sensor
    with pytest.raises(ShardError):
        api.lidar_scan_index(syn, "lidar")
