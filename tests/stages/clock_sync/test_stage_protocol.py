"""One source for the Teensy protocol: a recording simulated with another coded-PPS protocol records it in its
rig.yaml, and clock_sync decodes it with that protocol; with the firmware's default in the rig it cannot."""

from __future__ import annotations

import shutil
from dataclasses import asdict
from pathlib import Path

import pytest
import yaml

from pipeline.rig_bundle import load_rig
from schemas.rig import PpsProtocol
from stages.clock_sync import api
from stages.clock_sync.config import ClockSyncParams
from tests.helpers.stage_runs import clock_sync, decode_run

OTHER = PpsProtocol(block_s=128, max_code=4, wide_base_ms=30, wide_step_ms=20, split_rise_base_ms=40,
                    split_rise_step_ms=20, trigger_hz=50, trigger_high_ms=10)
PARAMS = ClockSyncParams(qa_figures=False, strict=True)


@pytest.fixture(scope="module")
def other_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from stages.simulate.presets import get_preset
    from stages.simulate.run import simulate

    tmp = tmp_path_factory.mktemp("other_protocol")
    simulate(get_preset("sync", 20.0), 4, (), tmp / "run", protocol=OTHER)
    return tmp / "run", decode_run(tmp / "run", tmp / "decoded")


def test_the_rig_bundle_records_the_protocol(other_run):
    run, _ = other_run
    assert yaml.safe_load((run / "rig" / "rig.yaml").read_text())["pps"] == asdict(OTHER)
    assert load_rig(run / "rig").rig.pps == OTHER


def test_clock_sync_decodes_with_the_rig_protocol(other_run, tmp_path: Path):
    run, decoded = other_run
    assert clock_sync(decoded, run, tmp_path / "synced", PARAMS, run / "truth") == 0
    rep = api.clock_report(tmp_path / "synced")
    assert rep["errors"] == [] and rep["pps"] == asdict(OTHER)
    assert all(e["status"] == "ok" for e in rep["sensors"].values())
    for sensor, bound_us in {"imu": 100.0, "cam0": 200.0, "event_camera_0": 20.0, "lidar": 50.0}.items():
        assert rep["sensors"][sensor]["accuracy"]["rms_us"] <= bound_us, sensor
    # the same recording with the firmware's default protocol in its rig: the codes do not decode
    rig = tmp_path / "rig"
    shutil.copytree(run / "rig", rig)
    doc = yaml.safe_load((rig / "rig.yaml").read_text())
    doc["pps"] = {}
    (rig / "rig.yaml").write_text(yaml.safe_dump(doc))
    assert clock_sync(decoded, rig, tmp_path / "wrong", PARAMS) == 1
    wrong = api.clock_report(tmp_path / "wrong")
    for sensor in ("imu", "cam0", "cam1", "event_camera_0", "event_camera_1"):
        assert wrong["sensors"][sensor]["status"] == "error", sensor
