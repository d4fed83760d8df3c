"""LiDAR-inertial fusion (`stages.odometry.fusion`) on the simulator's drive and IMU model (no recording)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.odometry.fusion import ImuNoise, ImuSeries, LidarPairs, fuse, imu_covers, imu_series, preintegrate
from stages.odometry.se3 import inv, so3_exp, so3_log
from stages.simulate.imu import GRAVITY_MPS2, ImuModel
from stages.simulate.imu import ImuNoise as SimImuNoise
from stages.simulate.trajectory import Trajectory as Drive

NOISE = ImuNoise(1.2e-4, 2.8e-3, 0.01, 0.1)
PAIRS = LidarPairs(1, 0.01, 1e-3)
EXACT = SimImuNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SimulatedDrive:
    """A 15 s simulated drive (start at rest, a turn, a stop): its 400 Hz IMU and mean gyro bias (3,) rad/s,
    10 Hz scan times t (N,) off the IMU grid and the true world_T_body Q (N,4,4) there, world = body at t[0]."""

    drive: Drive
    imu: ImuSeries
    gyro_bias: np.ndarray
    t: np.ndarray
    Q: np.ndarray


def _drive(seed: int = 3, noise: SimImuNoise | None = None) -> SimulatedDrive:
    drive = Drive(seed, 15.0)
    s = ImuModel(drive, 400.0, np.random.default_rng(0), noise).sample(drive.sample_times_ns(400.0))
    t = drive.sample_times_ns(10.0)[3:-3] + 1_234_567
    Q = drive.world_T_body(t)
    return SimulatedDrive(drive, ImuSeries(s.t_ns, s.accel_mps2, s.gyro_radps), s.gyro_bias_radps.mean(axis=0), t,
                          inv(Q[0]) @ Q)


def _tilted_lidar(t: np.ndarray, Q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """LiDAR-like poses: the truth bent by a pitch drift of 0.07 deg/s (each step's motion turned by the drift so
    far, as a registration drift does), plus 2e-4 rad / 4 mm of noise per scan."""
    drift = so3_exp(np.column_stack([0 * t, np.radians(0.07) * (t - t[0]) / 1e9, 0 * t]))
    L = Q.copy()
    L[:, :3, :3] = drift @ Q[:, :3, :3] @ so3_exp(rng.normal(0, 2e-4, (t.size, 3)))
    steps = np.einsum("nij,nj->ni", drift[:-1], np.diff(Q[:, :3, 3], axis=0))
    L[:, :3, 3] = np.concatenate([Q[:1, :3, 3], Q[0, :3, 3] + np.cumsum(steps, axis=0)])
    L[:, :3, 3] += rng.normal(0, 0.004, (t.size, 3))
    return L


def _rpe(P: np.ndarray, Q: np.ndarray, k: int = 2) -> tuple[float, float]:
    """RMS relative rotation (deg) and translation (m) error over k scans."""
    d = inv(inv(Q[:-k]) @ Q[k:]) @ (inv(P[:-k]) @ P[k:])
    rot = np.degrees(np.sqrt(np.mean(np.sum(so3_log(d[:, :3, :3]) ** 2, axis=1))))
    return float(rot), float(np.sqrt(np.mean(np.sum(d[:, :3, 3] ** 2, axis=1))))


def test_preintegrated_increments_match_the_true_motion() -> None:
    sim = _drive(noise=EXACT)
    drive, imu, t = sim.drive, sim.imu, sim.t
    pre = preintegrate(t, imu, np.zeros(3), np.zeros(3))
    assert pre.ok.all() and imu_covers(t, imu).all()
    W = drive.world_T_body(t)  # level world: gravity is -z
    Rt = np.swapaxes(W[:-1, :3, :3], 1, 2)
    v = drive.velocity_world_mps(t)
    g = np.array([0.0, 0.0, -GRAVITY_MPS2])
    dt = pre.increments.dt[:, None]
    rot_err = so3_log(np.swapaxes(pre.increments.dR, 1, 2) @ Rt @ W[1:, :3, :3])
    dv = np.einsum("nij,nj->ni", Rt, v[1:] - v[:-1] - g * dt)
    dp = np.einsum("nij,nj->ni", Rt, W[1:, :3, 3] - W[:-1, :3, 3] - v[:-1] * dt - 0.5 * g * dt**2)
    assert np.abs(rot_err).max() < 1e-6
    assert np.abs(pre.increments.dv - dv).max() < 1e-4
    assert np.abs(pre.increments.dp - dp).max() < 1e-5
    # the bias Jacobians predict a re-integration at other biases
    bg, ba = np.array([1e-3, -2e-3, 5e-4]), np.array([0.02, -0.01, 0.03])
    moved = preintegrate(t, imu, bg, ba).increments
    predicted = pre.increments.dv + pre.dv_bg @ bg + pre.dv_ba @ ba
    assert np.abs(moved.dv - predicted).max() < 1e-5


def test_fusion_removes_a_lidar_tilt_drift_and_estimates_the_biases() -> None:
    sim = _drive()
    t, Q = sim.t, sim.Q
    L = _tilted_lidar(t, Q, np.random.default_rng(1))
    out = fuse(t, L, sim.imu, NOISE, PAIRS)
    rot_before, trans_before = _rpe(L, Q)
    rot_after, trans_after = _rpe(out.world_T_body, Q)
    assert rot_after < rot_before / 4 and trans_after < trans_before / 4, (rot_after, trans_after)
    assert trans_after < 0.002
    tilt = np.degrees(so3_log(np.swapaxes(Q[:, :3, :3], 1, 2) @ out.world_T_body[:, :3, :3]))
    assert np.abs(tilt[:, :2]).max() < 0.2  # drift gone: 1 deg at the end before
    velocity_err = out.linear_mps - sim.drive.velocity_body_mps(t)
    assert np.sqrt(np.mean(np.sum(velocity_err**2, axis=1))) < 0.01
    assert np.abs(out.gyro_bias_radps[:2] - sim.gyro_bias[:2]).max() < 3e-4  # roll, pitch rates: through gravity


def test_fusion_bridges_an_imu_gap() -> None:
    sim = _drive()
    imu, t, Q = sim.imu, sim.t, sim.Q
    keep = (imu.t_ns < t[40]) | (imu.t_ns > t[43])
    gappy = ImuSeries(imu.t_ns[keep], imu.accel[keep], imu.gyro[keep])
    covered = imu_covers(t, gappy)
    assert not covered[40:43].any() and covered[:40].all() and covered[44:].all()
    L = _tilted_lidar(t, Q, np.random.default_rng(2))
    out = fuse(t, L, gappy, NOISE, PAIRS)
    assert np.isfinite(out.world_T_body).all()
    assert _rpe(out.world_T_body, Q)[1] < _rpe(L, Q)[1] / 2


def test_imu_series_removes_the_lever_arm() -> None:
    t = np.arange(0, 2_000_000_001, 2_500_000, dtype=np.int64)
    w = np.tile([0.0, 0.0, 0.5], (t.size, 1))  # steady yaw at 0.5 rad/s, body origin at rest
    r = np.array([1.0, 0.5, 0.2])
    accel_at_imu = np.tile([0.0, 0.0, GRAVITY_MPS2], (t.size, 1)) + np.cross(w, np.cross(w, r))
    body_T_imu = np.eye(4)
    body_T_imu[:3, 3] = r
    out = imu_series(t, accel_at_imu, w, body_T_imu)
    assert np.allclose(out.accel, [0.0, 0.0, GRAVITY_MPS2], atol=1e-9)
