"""Position smoother, IMU seed, evaluation and parameter checks (no recording; the IMU fusion: test_fusion)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.errors import ConfigError
from stages.odometry.backends import BackendContext, make_backend
from stages.odometry.evaluate import evaluate
from stages.odometry.params import OdometryParams, check_params
from stages.odometry.se3 import se3_exp
from stages.odometry.seed import seed_twist_from_imu
from stages.odometry.smooth import smooth_positions
from stages.odometry.trajectory import Trajectory


def _drive(n: int = 120) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n, dtype=np.int64) * 100_000_000
    twist = np.array([8.0, 0.0, 0.0, 0.01, -0.02, 0.2])
    wobble = np.sin(np.arange(n) / 7.0)[:, None] * np.array([0, 0, 0, 0.02, 0.01, 0.1])
    P = [np.eye(4)]
    for i in range(1, n):
        P.append(P[-1] @ se3_exp(((twist + wobble[i]) * 0.1)[None])[0])
    return t, np.asarray(P)


def test_smooth_positions_reduce_noise() -> None:
    t, P = _drive()
    p = P[:, :3, 3]
    noisy = p + np.random.default_rng(2).normal(0, 0.01, p.shape)
    out = smooth_positions(t, noisy, 0.01, 3.0)
    assert np.sqrt(np.mean((out - p) ** 2)) < 0.75 * np.sqrt(np.mean((noisy - p) ** 2))


def test_seed_from_a_standstill_then_acceleration() -> None:
    t = np.arange(0, 3_000_000_001, 2_500_000, dtype=np.int64)
    moving = t >= 1_000_000_000
    acc = np.tile([0.0, 0.0, 9.80665], (t.size, 1))
    acc[moving, 0] = 2.0
    gyr = np.zeros((t.size, 3))
    twist = seed_twist_from_imu(t, acc, gyr, int(t[-1]))
    assert twist is not None and twist[0] == pytest.approx(4.0, abs=0.02)
    assert seed_twist_from_imu(t[moving], acc[moving], gyr[moving], int(t[-1])) is None  # no standstill


def test_evaluate_is_zero_for_the_truth_and_sees_a_scale_error() -> None:
    t, P = _drive()
    truth = Trajectory(t, P)
    m = evaluate(Trajectory(t, P.copy()), truth)
    assert m["ape_trans_rmse_m"] < 1e-9 and m["rpe_0.2s_trans_rms_m"] < 1e-9 and m["velocity_rmse_mps"] < 1e-9
    scaled = P.copy()
    scaled[:, :3, 3] *= 1.01
    m = evaluate(Trajectory(t, scaled), truth)
    assert m["drift_pct"] == pytest.approx(1.0, rel=0.05)
    assert m["rpe_0.2s_trans_rms_m"] == pytest.approx(0.01 * 1.6, rel=0.05)


def test_bad_params_and_rko_without_imu_are_clear_errors() -> None:
    with pytest.raises(ConfigError, match="min_range_m"):
        check_params(replace(OdometryParams(), min_range_m=50.0, max_range_m=10.0))
    with pytest.raises(ConfigError, match="min_scans"):
        check_params(replace(OdometryParams(), min_scans=2))
    with pytest.raises(ConfigError, match="fusion_pair_scans"):
        check_params(replace(OdometryParams(), fusion_pair_scans=0))
    with pytest.raises(ConfigError, match="imu_accel_noise_mps2_sqrt_hz"):
        check_params(replace(OdometryParams(), imu_accel_noise_mps2_sqrt_hz=0.0))
    ctx = BackendContext(np.eye(4), None, None, np.zeros(6), 0.1)
    with pytest.raises(ConfigError, match="needs the VectorNav IMU"):
        make_backend(replace(OdometryParams(), backend="rko_lio"), ctx)
