"""VectorNav VN-100 model: specific force and angular rate in the IMU frame from the true trajectory.

The IMU frame is the body frame (x forward, y left, z up; IMU at the body origin, `body_T_imu` = identity).
Specific force f = R_world_body^T (a_world - g_world) with g_world = (0, 0, -9.80665) m/s^2, so a resting IMU
reads +9.80665 on z. Measurement = truth + bias + white noise; biases do a random walk. Noise densities are the
VN-100 datasheet's order of magnitude (gyro 0.0035 deg/s/sqrt(Hz), accel 0.14 mg/sqrt(Hz)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.simulate.trajectory import Trajectory

GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time noise densities and bias random walks (SI units)."""

    gyro_noise_radps_per_sqrt_hz: float = 6.1e-5
    accel_noise_mps2_per_sqrt_hz: float = 1.4e-3
    gyro_bias_walk_radps2_per_sqrt_hz: float = 2.0e-5
    accel_bias_walk_mps3_per_sqrt_hz: float = 2.0e-4
    gyro_bias0_radps: float = 1.0e-3
    accel_bias0_mps2: float = 2.0e-2


@dataclass(frozen=True)
class ImuSamples:
    """N samples: true and measured specific force (N,3) m/s^2 and angular rate (N,3) rad/s, biases (N,3)."""

    t_ns: np.ndarray
    accel_true_mps2: np.ndarray
    gyro_true_radps: np.ndarray
    accel_mps2: np.ndarray
    gyro_radps: np.ndarray
    accel_bias_mps2: np.ndarray
    gyro_bias_radps: np.ndarray


class ImuModel:
    """Stateful IMU: call `sample` with successive, increasing main-time arrays (bias state carries over)."""

    def __init__(self, trajectory: Trajectory, rate_hz: float, rng: np.random.Generator,
                 noise: ImuNoise | None = None) -> None:
        self.trajectory = trajectory
        self.rate_hz = rate_hz
        self.rng = rng
        self.noise = noise or ImuNoise()
        self._gyro_bias = rng.normal(0.0, self.noise.gyro_bias0_radps, 3)
        self._accel_bias = rng.normal(0.0, self.noise.accel_bias0_mps2, 3)

    def _walk(self, start: np.ndarray, n: int, density: float) -> np.ndarray:
        steps = self.rng.normal(0.0, density / np.sqrt(self.rate_hz), (n, 3))
        return start + np.cumsum(steps, axis=0)

    def sample(self, t_ns: np.ndarray) -> ImuSamples:
        """Measurements at main times `t_ns` (N,) int64."""
        n = len(t_ns)
        world_T_body = self.trajectory.world_T_body(t_ns)
        R = world_T_body[:, :3, :3]
        accel_world = self.trajectory.acceleration_world_mps2(t_ns) + np.array([0.0, 0.0, GRAVITY_MPS2])
        accel_true = np.einsum("nji,nj->ni", R, accel_world)
        gyro_true = self.trajectory.angular_velocity_body_radps(t_ns)
        gyro_bias = self._walk(self._gyro_bias, n, self.noise.gyro_bias_walk_radps2_per_sqrt_hz)
        accel_bias = self._walk(self._accel_bias, n, self.noise.accel_bias_walk_mps3_per_sqrt_hz)
        if n:
            self._gyro_bias, self._accel_bias = gyro_bias[-1], accel_bias[-1]
        sq = np.sqrt(self.rate_hz)
        gyro = gyro_true + gyro_bias + self.rng.normal(0.0, self.noise.gyro_noise_radps_per_sqrt_hz * sq, (n, 3))
        accel = accel_true + accel_bias + self.rng.normal(0.0, self.noise.accel_noise_mps2_per_sqrt_hz * sq, (n, 3))
        return ImuSamples(t_ns, accel_true, gyro_true, accel, gyro, accel_bias, gyro_bias)
