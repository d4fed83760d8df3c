"""clock_sync on the short `sync` recording with dropped messages (2 % of IMU and GPS messages lost), spurious
edges and a missed PPS: the IMU join survives the losses, and every row still maps accurately."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.shards import open_shards
from schemas.units import NS_PER_MS
from stages.clock_sync import api
from stages.clock_sync.config import ClockSyncParams
from tests.helpers.stage_runs import clock_sync, decode_run


@pytest.fixture(scope="module")
def synced(sync_faults_run: Path, tmp_path_factory: pytest.TempPathFactory, truth_of):
    tmp = tmp_path_factory.mktemp("sync_faults")
    decode_run(sync_faults_run, tmp / "decoded")
    clock_sync(tmp / "decoded", sync_faults_run, tmp / "synced", ClockSyncParams(qa_figures=False))
    syn = api.open_synced(tmp / "synced")
    return open_shards(tmp / "decoded"), syn, truth_of(sync_faults_run), api.clock_report(syn)


def _col(table, name):
    return table.column(name).to_numpy(zero_copy_only=False)


def test_dropped_imu_messages_keep_their_neighbours_times(synced):
    _, syn, truth, rep = synced
    imu, time = syn.read_table("imu/imu"), syn.read_table("imu/time")
    ti = truth.table("imu")
    assert imu.num_rows == int(ti["recorded"].sum()) < time.num_rows == ti["t_ns"].size
    assert syn.streams["imu/imu"]["info"]["unmapped_rows"] == 0
    j = truth.match(ti["t_dev_ns"], _col(imu, "t_dev_ns"))
    assert ti["recorded"][j].all()
    assert truth.rms_us(_col(imu, "t_ns") - ti["t_ns"][j]) <= 100.0
    k = truth.match(ti["t_dev_ns"], _col(time, "t_dev_ns"))
    assert truth.rms_us(_col(time, "t_ns") - ti["t_ns"][k]) <= 100.0
    assert rep["sensors"]["imu"]["missed_seconds"] == truth.faults()["missed_pps"]["seconds"]


def test_gps_with_dropped_fixes_and_flir_meta(synced):
    _, syn, truth, rep = synced
    gps = syn.read_table("gps/fix")
    tg = truth.table("gps")
    assert gps.num_rows == int(tg["recorded"].sum())
    t = _col(gps, "t_ns")
    assert np.median(np.abs(t - truth.nearest(tg["t_ns"][tg["recorded"]], t))) <= 5 * NS_PER_MS
    for cam in ("cam0", "cam1"):
        meta = syn.read_table(f"{cam}/meta")
        tf = truth.table(f"{cam}/frames")
        k = truth.match(tf["camera_time_ns"], _col(meta, "camera_time_ns"))
        assert truth.rms_us(_col(meta, "t_ns") - tf["t_mid_ns"][k]) <= 200.0
        assert rep["sensors"][cam]["status"] == "ok"
    assert rep["host"]["status"] == "ok"
