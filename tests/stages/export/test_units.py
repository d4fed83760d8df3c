"""The released units of the export's conversions, on small synthetic synced tables (no recording): the Ouster
IMU in g and deg/s (the simulator sends no Ouster IMU packets, so the seed-11 release leaves these empty) and CAN
speed in mph beside its time."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa

from pipeline.shards import ShardWriter
from stages.export.data_h5 import MPH_PER_KPH, _write_ouster_imu, write_car

G = 9.80665


def _synced(out: Path, stream: str, columns: dict[str, np.ndarray]) -> Path:
    schema = pa.schema([(k, pa.from_numpy_dtype(v.dtype)) for k, v in columns.items()])
    with ShardWriter(out, "clock_sync", {}) as writer:
        writer.table(stream, schema).append(columns)
    return out


def test_the_ouster_imu_is_released_in_g_and_deg_per_s(tmp_path: Path) -> None:
    t_ns = np.array([1_000_000_000, 1_010_000_000], np.int64)
    accel = np.array([[0.0, 0.0, G], [1.0, -2.0, 3.0]])
    gyro = np.array([[np.pi, 0.0, 0.0], [0.0, -np.pi / 2, 0.1]])
    cols = {"t_ns": t_ns} | {f"accel_{a}_mps2": accel[:, i] for i, a in enumerate("xyz")} \
        | {f"gyro_{a}_radps": gyro[:, i] for i, a in enumerate("xyz")}
    synced = _synced(tmp_path / "synced", "lidar/imu", cols)
    with h5py.File(tmp_path / "d.h5", "w") as f:
        _write_ouster_imu(f.create_group("ouster"), synced, "lidar")
        np.testing.assert_allclose(f["ouster/accel"][()], accel / G, rtol=1e-6)
        np.testing.assert_allclose(f["ouster/accel"][0], [0, 0, 1], atol=1e-7)
        np.testing.assert_allclose(f["ouster/ang_vel"][()], [[180, 0, 0], [0, -90, np.degrees(0.1)]], rtol=1e-6)
        np.testing.assert_array_equal(f["ouster/accel_t"][()], [1.0, 1.01])
        assert f["ouster/accel"].dtype == np.float32


def test_can_speed_is_released_in_mph_with_its_time(tmp_path: Path) -> None:
    cols = {"t_ns": np.array([2_000_000_000, 2_020_000_000], np.int64),
            "ENGINE_DATA.SPEED": np.array([100.0, np.nan]), "STEER.STEER_ANGLE": np.array([-5.0, 7.5])}
    synced = _synced(tmp_path / "synced", "can/signals", cols)
    with h5py.File(tmp_path / "d.h5", "w") as f:
        assert write_car(f, synced, "can/signals") == ["steer", "speed"]
        np.testing.assert_allclose(f["car/speed"][()], [[2.0, 100.0 * MPH_PER_KPH]], rtol=1e-6)  # NaN row dropped
        np.testing.assert_allclose(f["car/steer"][:, 1], [-5.0, 7.5])
        assert f["car/speed"].dtype == np.float32
