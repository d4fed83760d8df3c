"""Trajectory: pose vs velocity/acceleration/angular-rate consistency (finite differences); drive shape."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stages.simulate.trajectory import Trajectory

T0 = 1_700_000_000_123_456_789  # realistic absolute main-clock epoch: exercises the int64 time handling
H_NS = 1_000_000  # 1 ms central-difference step


@pytest.fixture(scope="module")
def traj() -> Trajectory:
    return Trajectory(seed=11, duration_s=15.0, t0_ns=T0)


def _times(traj: Trajectory) -> np.ndarray:
    return traj.t0_ns + np.arange(100_000_000, 14_900_000_000, 23_000_000, dtype=np.int64)


def test_velocity_and_acceleration_match_finite_differences(traj: Trajectory) -> None:
    t = _times(traj)
    p = traj.world_T_body(t)[:, :3, 3]
    pp, pm = traj.world_T_body(t + H_NS)[:, :3, 3], traj.world_T_body(t - H_NS)[:, :3, 3]
    v_fd = (pp - pm) / 2e-3
    a_fd = (pp - 2 * p + pm) / 1e-6
    np.testing.assert_allclose(v_fd, traj.velocity_world_mps(t), atol=1e-5)
    np.testing.assert_allclose(a_fd, traj.acceleration_world_mps2(t), atol=2e-4)
    speed = np.linalg.norm(traj.velocity_world_mps(t), axis=1)
    np.testing.assert_allclose(speed, traj.speed_mps(t), atol=1e-9)
    r = traj.world_T_body(t)[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,nj->ni", r, v_fd), traj.velocity_body_mps(t), atol=1e-5)


def test_angular_velocity_and_acceleration_match_finite_differences(traj: Trajectory) -> None:
    t = _times(traj)
    rp, rm = traj.world_T_body(t + H_NS)[:, :3, :3], traj.world_T_body(t - H_NS)[:, :3, :3]
    w_fd = Rotation.from_matrix(np.einsum("nji,njk->nik", rm, rp)).as_rotvec() / 2e-3  # body-frame rate
    w = traj.angular_velocity_body_radps(t)
    np.testing.assert_allclose(w_fd, w, atol=2e-6)
    assert np.abs(w[:, :2]).max() > 1e-3, "suspension pitch/roll rates should be present"
    wd_fd = (traj.angular_velocity_body_radps(t + H_NS) - traj.angular_velocity_body_radps(t - H_NS)) / 2e-3
    np.testing.assert_allclose(wd_fd, traj.angular_acceleration_body_radps2(t), atol=1e-3)
    np.testing.assert_allclose(traj.yaw_rate_radps(t), w[:, 2], atol=2e-3)  # heading rate ~ body z rate


def test_drive_starts_at_rest_accelerates_turns_and_stops(traj: Trajectory) -> None:
    start = traj.world_T_body(np.array([traj.t0_ns]))[0]
    np.testing.assert_allclose(start, np.eye(4), atol=1e-12)
    t = traj.sample_times_ns(50.0)
    s = traj.speed_mps(t)
    rel = (t - traj.t0_ns) / 1e9
    assert s[rel < 0.45].max() == 0.0 and s[rel > 14.05].max() < 1e-9
    assert 9.5 <= s.max() <= 12.5
    acc = np.linalg.norm(traj.acceleration_world_mps2(t), axis=1)
    assert acc.max() < 4.0, "accelerations stay car-like"
    heading = np.unwrap(np.arctan2(traj.world_T_body(t)[:, 1, 0], traj.world_T_body(t)[:, 0, 0]))
    assert np.abs(heading[-1] - heading[0]) > np.deg2rad(40.0)
    assert np.abs(traj.yaw_rate_radps(t)).max() > 0.1
    assert traj.path_length_m == pytest.approx(float(traj.distance_m(np.array([traj.t_end_ns]))[0]))
    chord = np.linalg.norm(np.diff(traj.world_T_body(t)[:, :3, 3], axis=0), axis=1).sum()
    assert chord == pytest.approx(traj.path_length_m, rel=1e-4)


def test_rotations_are_orthonormal_and_outside_times_clamp(traj: Trajectory) -> None:
    t = np.array([traj.t0_ns - 5_000_000_000, traj.t0_ns + 7_000_000_000, traj.t_end_ns + 9_000_000_000])
    pose = traj.world_T_body(t)
    np.testing.assert_allclose(
        np.einsum("nji,njk->nik", pose[:, :3, :3], pose[:, :3, :3]),
        np.broadcast_to(np.eye(3), (3, 3, 3)),
        atol=1e-12,
    )
    np.testing.assert_allclose(pose[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(pose[2], traj.world_T_body(np.array([traj.t_end_ns]))[0], atol=1e-12)
    assert traj.speed_mps(t[[0, 2]]).max() == 0.0


def test_seeded_and_validated() -> None:
    a, b, c = Trajectory(3, 15.0), Trajectory(3, 15.0), Trajectory(4, 15.0)
    t = a.sample_times_ns(10.0)
    np.testing.assert_array_equal(a.world_T_body(t), b.world_T_body(t))
    assert np.abs(a.world_T_body(t) - c.world_T_body(t)).max() > 1.0
    long = Trajectory(5, 90.0)
    tl = long.sample_times_ns(5.0)
    heading = np.unwrap(np.arctan2(long.world_T_body(tl)[:, 1, 0], long.world_T_body(tl)[:, 0, 0]))
    assert np.abs(heading).max() < np.deg2rad(120.0), "long drives meander but do not loop back"
    with pytest.raises(ValueError, match="duration_s"):
        Trajectory(1, 3.0)
