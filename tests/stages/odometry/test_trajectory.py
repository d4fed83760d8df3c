"""SE(3) exp/log, interpolation and body velocities (no recording needed)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import OctoError
from stages.odometry.se3 import inv, se3_exp, se3_log
from stages.odometry.trajectory import Trajectory, body_velocities

TWIST = np.array([8.0, 0.3, -0.1, 0.02, -0.01, 0.25])  # body frame [v m/s, w rad/s]


def _constant_twist(t_ns: np.ndarray) -> np.ndarray:
    start = se3_exp(np.array([[1.0, 2.0, 0.5, 0.1, -0.2, 1.0]]))[0]
    return start @ se3_exp(t_ns[:, None].astype(np.float64) * 1e-9 * TWIST[None, :])


def test_exp_log_round_trip() -> None:
    xi = np.random.default_rng(0).normal(0, 1, (50, 6))
    xi[:, 3:] = np.clip(xi[:, 3:], -1, 1)
    assert np.allclose(se3_log(se3_exp(xi)), xi, atol=1e-9)
    T = se3_exp(xi)
    assert np.allclose(inv(T) @ T, np.eye(4), atol=1e-12)
    tiny = np.array([[1e-3, 0, 0, 1e-9, 0, 0]])
    assert np.allclose(se3_log(se3_exp(tiny)), tiny, atol=1e-15)


def test_interpolation_is_exact_on_a_constant_twist() -> None:
    knots = np.arange(0, 1_000_000_001, 100_000_000, dtype=np.int64)
    traj = Trajectory(knots, _constant_twist(knots))
    t = np.array([0, 1, 37_000_000, 512_345_678, 1_000_000_000], np.int64)
    assert np.allclose(traj.poses_at(t), _constant_twist(t), atol=1e-9)
    assert np.allclose(traj.poses_at(knots), traj.world_T_body, atol=1e-12)
    lin, ang = traj.velocities_at(t)
    # body linear velocity of a constant twist: R^T dp/dt = V(phi t) ... equals rho only for a pure translation;
    # the angular part is exact, the speed is |rho| to first order
    assert np.allclose(ang, TWIST[3:], atol=1e-9)
    assert np.allclose(np.linalg.norm(lin, axis=1), np.linalg.norm(TWIST[:3]), rtol=1e-3)


def test_body_velocities_of_a_straight_drive() -> None:
    t = np.arange(0, 10, dtype=np.int64) * 100_000_000
    poses = np.tile(np.eye(4), (10, 1, 1))
    yaw = np.deg2rad(30)
    poses[:, :3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    poses[:, 0, 3], poses[:, 1, 3] = 5.0 * np.cos(yaw) * t * 1e-9, 5.0 * np.sin(yaw) * t * 1e-9
    lin, ang = body_velocities(t, poses)
    assert np.allclose(lin, [5.0, 0, 0]) and np.allclose(ang, 0)


def test_outside_the_span_is_a_clear_error() -> None:
    knots = np.array([0, 100, 200], np.int64)
    traj = Trajectory(knots, _constant_twist(knots))
    with pytest.raises(OctoError, match="outside its span"):
        traj.poses_at(np.array([50, 201]))
    with pytest.raises(OctoError, match="strictly increasing"):
        Trajectory(np.array([0, 0]), np.tile(np.eye(4), (2, 1, 1)))
