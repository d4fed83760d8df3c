"""LiDAR-inertial smoothing of the whole trajectory: the refined LiDAR poses fused with the IMU.

States per scan i (at its reference time t_i, world = body at the first scan, not level): world_R_body R_i,
position p_i (m) and world velocity v_i (m/s); globals: the gyro bias b_g (rad/s) and accelerometer bias b_a
(m/s^2), constant over the sequence, body frame, and the direction of gravity g (world frame, |g| standard).
Factors, each whitened by its standard deviation:

- IMU between consecutive scans (`preintegrate`, Forster et al. 2017): the body-frame increments dR, dv, dp
  integrated from the bias-corrected gyro and accelerometer, against R_i^T R_{i+1}, R_i^T (v_{i+1} - v_i - g dt),
  R_i^T (p_{i+1} - p_i - v_i dt - g dt^2 / 2); sigmas from the noise densities (`ImuNoise`). Intervals the
  IMU does not cover get a loose constant-velocity factor instead.
- LiDAR relative poses over k = 1..`pair_scans` scans: R_i^T R_{i+k} and the body-frame translation
  R_i^T (p_{i+k} - p_i) against the same of the LiDAR poses. Their shape over a few scans is measured; their
  drift (a slow tilt of the whole trajectory, e.g. 0.07 deg/s of pitch from kiss-icp on mini) is not, so
  gravity (through the accelerometer) fixes roll and pitch and the gyro the short-term rotation.
- gauge and priors: R_0, p_0 at the LiDAR's first pose; the biases near zero (`ImuNoise` bias sigmas).

Solved by Gauss-Newton (sparse normal equations; Jacobians to first order in the residual rotations, which are
small; the IMU is re-integrated at the current biases every round).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from schemas.units import NS_PER_S
from stages.odometry.se3 import hat, so3_exp, so3_log
from stages.odometry.seed import STANDARD_GRAVITY
from stages.odometry.trajectory import body_velocities

MAX_IMU_GAP_NS = 50_000_000
LOOSE_VELOCITY_MPS = 1.0  # per interval without IMU: velocity change sigma
LOOSE_POSITION_M = 0.05  # per interval without IMU: deviation from constant velocity
GAUGE_SIGMA = 1e-6  # the first pose held at the LiDAR's (rad, m)


@dataclass(frozen=True)
class ImuNoise:
    """IMU noise model (body frame): white-noise densities and the prior sigmas of the constant biases."""

    gyro_radps_sqrt_hz: float
    accel_mps2_sqrt_hz: float
    gyro_bias_radps: float
    accel_bias_mps2: float


@dataclass(frozen=True)
class LidarPairs:
    """The LiDAR relative-pose factors: over 1..pair_scans scans, noise sigma_m (m) and sigma_rad (rad)."""

    pair_scans: int
    sigma_m: float
    sigma_rad: float


@dataclass(frozen=True)
class ImuSeries:
    """IMU samples in the body frame: t_ns (K,) int64 sorted, specific force (K,3) m/s^2, rate (K,3) rad/s."""

    t_ns: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray


@dataclass(frozen=True)
class Increments:
    """Body-frame IMU increments over M intervals: dR (M,3,3), dv (M,3) m/s, dp (M,3) m, dt (M,) s."""

    dR: np.ndarray
    dv: np.ndarray
    dp: np.ndarray
    dt: np.ndarray


@dataclass(frozen=True)
class Preintegrated:
    """Increments at the current biases, their (M,3,3) Jacobians in b_g / b_a, and ok (M,) bool (IMU covers)."""

    increments: Increments
    dR_bg: np.ndarray
    dv_bg: np.ndarray
    dv_ba: np.ndarray
    dp_bg: np.ndarray
    dp_ba: np.ndarray
    ok: np.ndarray


@dataclass(frozen=True)
class FusedTrajectory:
    """world_T_body (N,4,4), body linear (N,3) m/s and angular (N,3) rad/s velocity, the biases (3,) each."""

    world_T_body: np.ndarray
    linear_mps: np.ndarray
    angular_radps: np.ndarray
    gyro_bias_radps: np.ndarray
    accel_bias_mps2: np.ndarray


def imu_series(t_ns: np.ndarray, accel: np.ndarray, gyro: np.ndarray, body_T_imu: np.ndarray) -> ImuSeries:
    """Body-frame samples (`seed.imu_arrays`: already rotated into the body frame) moved to the body origin: the
    specific force of an IMU at r = body_T_imu's translation less the lever arm's alpha x r + w x (w x r)
    (angular acceleration alpha from the gyro's central differences)."""
    r = np.asarray(body_T_imu, np.float64)[:3, 3]
    if not np.any(r):
        return ImuSeries(t_ns, accel, gyro)
    alpha = np.gradient(gyro, (t_ns - t_ns[0]).astype(np.float64) / NS_PER_S, axis=0)
    lever = np.cross(alpha, r) + np.cross(gyro, np.cross(gyro, r))
    return ImuSeries(t_ns, accel - lever, gyro)


def _substep_times(t_ns: np.ndarray, imu_t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, L+1) int64 sub-step times of each interval [t_i, t_{i+1}] (the interval's ends and the IMU samples
    inside, padded with the end: zero-length steps), and ok (M,) bool: the IMU covers it without a gap."""
    a, b = t_ns[:-1], t_ns[1:]
    lo = np.searchsorted(imu_t_ns, a, side="right")
    hi = np.searchsorted(imu_t_ns, b, side="left")
    count = hi - lo
    width = int(count.max(initial=0)) + 2
    k = np.arange(width)[None, :]
    inner = np.clip(lo[:, None] + k - 1, 0, imu_t_ns.size - 1)
    times = np.where(k == 0, a[:, None], np.where(k <= count[:, None], imu_t_ns[inner], b[:, None]))
    covered = (a >= imu_t_ns[0]) & (b <= imu_t_ns[-1])
    ok = covered & (np.diff(times, axis=1).max(axis=1) <= MAX_IMU_GAP_NS)
    return times, ok


def _integrate(times: np.ndarray, imu: ImuSeries, bg: np.ndarray, ba: np.ndarray) -> Increments:
    """Increments over each row of sub-step times (midpoint rule, rates linear between samples)."""
    w = _interp(times, imu, imu.gyro)
    f = _interp(times, imu, imu.accel)
    m = times.shape[0]
    dR, dv, dp = np.tile(np.eye(3), (m, 1, 1)), np.zeros((m, 3)), np.zeros((m, 3))
    for k in range(times.shape[1] - 1):
        h = ((times[:, k + 1] - times[:, k]) / NS_PER_S)[:, None]
        rot = (0.5 * (w[:, k] + w[:, k + 1]) - bg) * h
        acc = np.einsum("mij,mj->mi", dR @ so3_exp(0.5 * rot), 0.5 * (f[:, k] + f[:, k + 1]) - ba)
        dp = dp + dv * h + 0.5 * acc * h**2
        dv = dv + acc * h
        dR = dR @ so3_exp(rot)
    return Increments(dR, dv, dp, (times[:, -1] - times[:, 0]) / NS_PER_S)


def _interp(t_ns: np.ndarray, imu: ImuSeries, values: np.ndarray) -> np.ndarray:
    """(..., 3) IMU values (K,3) linearly interpolated at int64 times t_ns (...) (relative to the first sample,
    so the float arithmetic keeps the nanoseconds)."""
    t = (t_ns - imu.t_ns[0]).astype(np.float64).reshape(-1)
    ref = (imu.t_ns - imu.t_ns[0]).astype(np.float64)
    return np.column_stack([np.interp(t, ref, values[:, c]) for c in range(3)]).reshape(*t_ns.shape, 3)


def preintegrate(t_ns: np.ndarray, imu: ImuSeries, bg: np.ndarray, ba: np.ndarray,
                 eps: float = 1e-4) -> Preintegrated:
    """IMU increments between consecutive times t_ns (N,) at biases bg, ba (3,), with their bias Jacobians
    (finite differences of step eps: the increments are close to linear in the biases)."""
    times, ok = _substep_times(t_ns, imu.t_ns)
    base = _integrate(times, imu, bg, ba)
    jac = {name: np.zeros((t_ns.size - 1, 3, 3)) for name in ("dR_bg", "dv_bg", "dv_ba", "dp_bg", "dp_ba")}
    for c in range(3):
        step = np.eye(3)[c] * eps
        g = _integrate(times, imu, bg + step, ba)
        a = _integrate(times, imu, bg, ba + step)
        jac["dR_bg"][:, :, c] = so3_log(np.swapaxes(base.dR, 1, 2) @ g.dR) / eps
        jac["dv_bg"][:, :, c] = (g.dv - base.dv) / eps
        jac["dp_bg"][:, :, c] = (g.dp - base.dp) / eps
        jac["dv_ba"][:, :, c] = (a.dv - base.dv) / eps
        jac["dp_ba"][:, :, c] = (a.dp - base.dp) / eps
    return Preintegrated(base, ok=ok, **jac)


@dataclass(frozen=True)
class _State:
    """The unknowns: R (N,3,3) world_R_body, p (N,3) m and v (N,3) m/s (world), bg (3,) rad/s and ba (3,) m/s^2
    (body), g (3,) m/s^2 (world)."""

    R: np.ndarray
    p: np.ndarray
    v: np.ndarray
    bg: np.ndarray
    ba: np.ndarray
    g: np.ndarray

    def tangent_basis(self) -> np.ndarray:
        """(3,2) unit vectors orthogonal to g: the two directions gravity may turn in."""
        u = self.g / np.linalg.norm(self.g)
        e1 = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
        e1 /= np.linalg.norm(e1)
        return np.column_stack([e1, np.cross(u, e1)])

    def moved(self, dx: np.ndarray) -> _State:
        """The state moved by a step dx (9N+8,): rotations on the right, gravity turned by its tangent angles."""
        n = self.R.shape[0]
        d, glob = dx[:9 * n].reshape(n, 3, 3), dx[9 * n:]
        g = so3_exp((self.tangent_basis() @ glob[6:8])[None])[0] @ self.g
        return _State(self.R @ so3_exp(d[:, 0]), self.p + d[:, 1], self.v + d[:, 2], self.bg + glob[:3],
                      self.ba + glob[3:6], g)


class _System:
    """Whitened residuals and their sparse Jacobian, assembled factor block by factor block.

    Columns: scan i's rotation (right perturbation) 9i..9i+2, position 9i+3.., velocity 9i+6..; then b_g, b_a
    (3 each) and gravity's two tangent angles."""

    def __init__(self, n: int) -> None:
        self.globals = 9 * n
        self.res: list[np.ndarray] = []
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.size = 0

    @staticmethod
    def state(i: np.ndarray, part: int) -> np.ndarray:
        """(F,3) columns of part 0 (rotation), 1 (position) or 2 (velocity) of scans i (F,)."""
        return 9 * i[:, None] + 3 * part + np.arange(3)[None, :]

    def glob(self, start: int, width: int, f: int) -> np.ndarray:
        """(F,width) columns of the globals from offset start (0 b_g, 3 b_a, 6 gravity)."""
        return np.broadcast_to(self.globals + start + np.arange(width), (f, width))

    def factor(self, r: np.ndarray, sigma: np.ndarray | float,
               blocks: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Add F residuals r (F,3) with sigma (F,) or scalar and Jacobian blocks [(cols (F,c), J (F,3,c))]."""
        f = r.shape[0]
        s = np.broadcast_to(np.asarray(sigma, np.float64), (f,))[:, None]
        rows = self.size + np.arange(3 * f).reshape(f, 3)
        self.res.append((r / s).reshape(-1))
        for cols, J in blocks:
            c = cols.shape[1]
            self.rows.append(np.repeat(rows, c, axis=1).reshape(-1))
            self.cols.append(np.tile(cols, (1, 3)).reshape(-1))
            self.vals.append((np.broadcast_to(J, (f, 3, c)) / s[:, :, None]).reshape(-1))
        self.size += 3 * f

    def step(self) -> np.ndarray:
        """The Gauss-Newton step (9N+8,): the solution of J^T J dx = -J^T r."""
        r = np.concatenate(self.res)
        J = sp.csr_matrix((np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
                          shape=(self.size, self.globals + 8))
        return np.asarray(-spsolve((J.T @ J).tocsc(), J.T @ r))


EYE = np.eye(3)


def _imu_factors(system: _System, s: _State, pre: Preintegrated, noise: ImuNoise) -> None:
    """IMU increments between consecutive scans where the IMU covers the interval (module docstring)."""
    i = np.flatnonzero(pre.ok)
    j, f = i + 1, i.size
    inc = pre.increments
    dt = inc.dt[i][:, None]
    Rt = np.swapaxes(s.R[i], 1, 2)
    dRt = np.swapaxes(inc.dR[i], 1, 2)
    system.factor(so3_log(dRt @ Rt @ s.R[j]), noise.gyro_radps_sqrt_hz * np.sqrt(dt[:, 0]), [
        (system.state(i, 0), -dRt), (system.state(j, 0), EYE), (system.glob(0, 3, f), -pre.dR_bg[i])])
    gB = Rt @ (hat(s.g[None])[0] @ s.tangent_basis())  # d(-R_i^T g)/d(gravity angles)
    w_v = np.einsum("fij,fj->fi", Rt, s.v[j] - s.v[i] - s.g * dt)
    system.factor(w_v - inc.dv[i], noise.accel_mps2_sqrt_hz * np.sqrt(dt[:, 0]), [
        (system.state(i, 0), hat(w_v)), (system.state(j, 2), Rt), (system.state(i, 2), -Rt),
        (system.glob(0, 3, f), -pre.dv_bg[i]), (system.glob(3, 3, f), -pre.dv_ba[i]),
        (system.glob(6, 2, f), gB * dt[:, :, None])])
    w_p = np.einsum("fij,fj->fi", Rt, s.p[j] - s.p[i] - s.v[i] * dt - 0.5 * s.g * dt**2)
    system.factor(w_p - inc.dp[i], noise.accel_mps2_sqrt_hz * dt[:, 0] ** 1.5 / np.sqrt(3.0), [
        (system.state(i, 0), hat(w_p)), (system.state(j, 1), Rt), (system.state(i, 1), -Rt),
        (system.state(i, 2), -Rt * dt[:, :, None]),
        (system.glob(0, 3, f), -pre.dp_bg[i]), (system.glob(3, 3, f), -pre.dp_ba[i]),
        (system.glob(6, 2, f), gB * (0.5 * dt**2)[:, :, None])])


def _loose_factors(system: _System, s: _State, pre: Preintegrated) -> None:
    """Intervals without IMU: velocity nearly constant, position following the mean velocity (world frame)."""
    i = np.flatnonzero(~pre.ok)
    if i.size == 0:
        return
    j = i + 1
    dt = pre.increments.dt[i][:, None]
    half = -0.5 * EYE * dt[:, :, None]
    system.factor(s.v[j] - s.v[i], LOOSE_VELOCITY_MPS, [(system.state(j, 2), EYE), (system.state(i, 2), -EYE)])
    system.factor(s.p[j] - s.p[i] - 0.5 * (s.v[i] + s.v[j]) * dt, LOOSE_POSITION_M, [
        (system.state(j, 1), EYE), (system.state(i, 1), -EYE), (system.state(i, 2), half),
        (system.state(j, 2), half)])


def _lidar_factors(system: _System, s: _State, lidar: np.ndarray, pairs: LidarPairs) -> None:
    """Relative poses of the LiDAR poses (N,4,4) over 1..pairs.pair_scans scans (module docstring)."""
    n = s.R.shape[0]
    for k in range(1, min(pairs.pair_scans, n - 1) + 1):
        i = np.arange(n - k)
        j = i + k
        Zt = np.swapaxes(lidar[i, :3, :3], 1, 2)
        Yt = np.swapaxes(Zt @ lidar[j, :3, :3], 1, 2)
        Rt = np.swapaxes(s.R[i], 1, 2)
        system.factor(so3_log(Yt @ Rt @ s.R[j]), pairs.sigma_rad,
                      [(system.state(i, 0), -Yt), (system.state(j, 0), EYE)])
        w = np.einsum("fij,fj->fi", Rt, s.p[j] - s.p[i])
        meas = np.einsum("fij,fj->fi", Zt, lidar[j, :3, 3] - lidar[i, :3, 3])
        system.factor(w - meas, pairs.sigma_m,
                      [(system.state(i, 0), hat(w)), (system.state(j, 1), Rt), (system.state(i, 1), -Rt)])


def _prior_factors(system: _System, s: _State, lidar: np.ndarray, noise: ImuNoise) -> None:
    """Gauge (the first pose at the LiDAR's) and the bias priors."""
    first = np.zeros(1, np.int64)
    system.factor(so3_log(lidar[:1, :3, :3].transpose(0, 2, 1) @ s.R[:1]), GAUGE_SIGMA,
                  [(system.state(first, 0), EYE)])
    system.factor(s.p[:1] - lidar[:1, :3, 3], GAUGE_SIGMA, [(system.state(first, 1), EYE)])
    system.factor(s.bg[None], noise.gyro_bias_radps, [(system.glob(0, 3, 1), EYE)])
    system.factor(s.ba[None], noise.accel_bias_mps2, [(system.glob(3, 3, 1), EYE)])


def _initial_state(t_ns: np.ndarray, lidar: np.ndarray, pre: Preintegrated) -> _State:
    """LiDAR poses, their velocities (central differences), zero biases, and gravity from the velocity change
    over the covered intervals against the rotated IMU increments at zero bias (v_{i+1} - v_i = g dt_i + R_i dv_i)."""
    R, p = lidar[:, :3, :3].copy(), lidar[:, :3, 3].copy()
    lin, _ = body_velocities(t_ns, lidar)
    v = np.einsum("nij,nj->ni", R, lin)
    ok = pre.ok
    turned = np.einsum("mij,mj->mi", R[:-1][ok], pre.increments.dv[ok])
    g = ((v[1:] - v[:-1])[ok] - turned).sum(axis=0) / pre.increments.dt[ok].sum()
    return _State(R, p, v, np.zeros(3), np.zeros(3), g / np.linalg.norm(g) * STANDARD_GRAVITY)


def imu_covers(t_ns: np.ndarray, imu: ImuSeries) -> np.ndarray:
    """(N-1,) bool: the IMU covers the interval between consecutive times t_ns (N,) without a gap."""
    return _substep_times(t_ns, imu.t_ns)[1]


def fuse(t_ns: np.ndarray, lidar: np.ndarray, imu: ImuSeries, noise: ImuNoise, pairs: LidarPairs,
         rounds: int = 4) -> FusedTrajectory:
    """The LiDAR poses (N,4,4) world_T_body at t_ns (N,) fused with the IMU (see the module docstring); the IMU
    must cover at least one interval (`imu_covers`). `rounds` Gauss-Newton rounds (4: converged to ~1e-8 m)."""
    pre = preintegrate(t_ns, imu, np.zeros(3), np.zeros(3))
    s = _initial_state(t_ns, lidar, pre)
    for k in range(rounds):
        if k:
            pre = preintegrate(t_ns, imu, s.bg, s.ba)
        system = _System(t_ns.size)
        _imu_factors(system, s, pre, noise)
        _loose_factors(system, s, pre)
        _lidar_factors(system, s, lidar, pairs)
        _prior_factors(system, s, lidar, noise)
        s = s.moved(system.step())
    P = np.tile(np.eye(4), (t_ns.size, 1, 1))
    P[:, :3, :3], P[:, :3, 3] = s.R, s.p
    lin = np.einsum("nji,nj->ni", s.R, s.v)
    ang = _interp(t_ns, imu, imu.gyro) - s.bg
    return FusedTrajectory(P, lin, ang, s.bg, s.ba)
