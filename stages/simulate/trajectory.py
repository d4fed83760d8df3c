"""Seeded, smooth (C2) planar drive of the ego car with small suspension pitch/roll.

The drive starts at rest at the world origin heading +x (east), accelerates, turns at least once, brakes to
a stop and rests. Longitudinal acceleration and yaw rate are sums of smootherstep ramps, so speed, heading and
their derivatives are closed-form; the planar position is the exact integral of the velocity (Gauss-Legendre
quadrature from a 10 ms knot table), so positions, velocities and accelerations agree to ~1e-12.

Pitch follows longitudinal acceleration (nose dips when braking) and roll follows lateral acceleration (the
body leans out of the turn); the angular velocity returned is the exact derivative of that attitude.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from schemas.units import NS_PER_S

log = logging.getLogger(__name__)

_KNOT_DT_S = 0.01
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
# Suspension gains: rad of pitch per m/s^2 of longitudinal acceleration, rad of roll per m/s^2 lateral.
PITCH_PER_ACCEL_RAD = 0.006
ROLL_PER_LATERAL_ACCEL_RAD = 0.005


@dataclass(frozen=True)
class _Ramps:
    """Sum of smootherstep ramps f(t) = sum_i amp_i * S((t - start_i) / dur_i), S = 6u^5 - 15u^4 + 10u^3.

    Only the ramps in progress somewhere in a query's time span are evaluated term by term; ramps that ended
    before the span are summed in closed form (constant value, polynomial integrals) and ramps that start after
    it contribute nothing. A long drive has hundreds of ramps, so this keeps the cost ~ samples x (few ramps).
    """

    start_s: np.ndarray
    dur_s: np.ndarray
    amp: np.ndarray

    def _active(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(in-progress ramp mask, ended ramp mask) for the span of `t_s`."""
        t_s = np.asarray(t_s)
        lo, hi = (float(t_s.min()), float(t_s.max())) if t_s.size else (0.0, -1.0)
        end = self.start_s + self.dur_s
        ended = end <= lo
        return ~ended & (self.start_s < hi), ended

    def _u(self, t_s: np.ndarray, m: np.ndarray) -> np.ndarray:
        return (t_s[..., None] - self.start_s[m]) / self.dur_s[m]

    def value(self, t_s: np.ndarray) -> np.ndarray:
        m, ended = self._active(t_s)
        u = np.clip(self._u(t_s, m), 0.0, 1.0)
        return (self.amp[m] * u**3 * (10.0 + u * (-15.0 + 6.0 * u))).sum(-1) + self.amp[ended].sum()

    def integral(self, t_s: np.ndarray) -> np.ndarray:
        """Integral from -inf (all ramps start at 0) to t."""
        m, ended = self._active(t_s)
        u = self._u(t_s, m)
        uc = np.clip(u, 0.0, 1.0)
        inner = uc**4 * (2.5 + uc * (-3.0 + uc))
        tail = np.maximum(u - 1.0, 0.0)
        a, st, d = self.amp[ended], self.start_s[ended], self.dur_s[ended]
        done = a.sum() * t_s - (a * (st + 0.5 * d)).sum()  # sum of amp * (t - start - dur / 2)
        return (self.amp[m] * self.dur_s[m] * (inner + tail)).sum(-1) + done

    def integral2(self, t_s: np.ndarray) -> np.ndarray:
        """Double integral from -inf to t."""
        m, ended = self._active(t_s)
        u = self._u(t_s, m)
        uc = np.clip(u, 0.0, 1.0)
        inner = uc**5 * (0.5 + uc * (-0.5 + uc / 7.0))
        tail = np.maximum(u - 1.0, 0.0)
        # ended ramp i: amp * (dur^2 / 7 + dur * s / 2 + s^2 / 2) with s = t - end_i, expanded in powers of t
        a, d = self.amp[ended], self.dur_s[ended]
        e = self.start_s[ended] + d
        c0 = (a * (d**2 / 7.0 - 0.5 * d * e + 0.5 * e**2)).sum()
        c1 = (a * (0.5 * d - e)).sum()
        c2 = 0.5 * a.sum()
        done = c0 + c1 * t_s + c2 * t_s**2
        return (self.amp[m] * self.dur_s[m] ** 2 * (inner + 0.5 * tail + 0.5 * tail**2)).sum(-1) + done

    def d1(self, t_s: np.ndarray) -> np.ndarray:
        m, _ = self._active(t_s)
        u = np.clip(self._u(t_s, m), 0.0, 1.0)
        return (self.amp[m] / self.dur_s[m] * 30.0 * u**2 * (1.0 - u) ** 2).sum(-1)

    def d2(self, t_s: np.ndarray) -> np.ndarray:
        m, _ = self._active(t_s)
        u = np.clip(self._u(t_s, m), 0.0, 1.0)
        return (self.amp[m] / self.dur_s[m] ** 2 * 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)).sum(-1)


def _rot_zyx(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N,3,3) rotation Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    r = np.empty(yaw.shape + (3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


class Trajectory:
    """Ego drive in the world frame (z up, origin = start pose); body frame x forward, y left, z up.

    All methods take int64 main-clock ns arrays (any shape (N,)); times before the start or after the end
    return the rest poses there. `t0_ns` is the main-clock time of the drive's start.
    """

    def __init__(self, seed: int, duration_s: float, t0_ns: int = 0, cruise_speed_mps: float | None = None,
                 max_lateral_accel_mps2: float = 2.6) -> None:
        if duration_s < 8.0:
            raise ValueError(f"Trajectory duration_s={duration_s} is too short; use >= 8 s "
                             "(rest, accelerate, turn, stop)")
        rng = np.random.default_rng(seed)
        self.seed = int(seed)
        self.duration_s = float(duration_s)
        self.t0_ns = int(t0_ns)
        self.t_end_ns = self.t0_ns + int(round(self.duration_s * NS_PER_S))
        self._speed, self._yaw_rate = self._plan(rng, cruise_speed_mps, max_lateral_accel_mps2)
        self._build_knots()
        log.debug("trajectory seed=%d duration=%.1fs length=%.1fm", seed, duration_s, self.path_length_m)

    # ------------------------------------------------------------------ planning
    def _plan(self, rng: np.random.Generator, cruise: float | None, lat_max: float) -> tuple[_Ramps, _Ramps]:
        d = self.duration_s
        rest0, rest1, tau = 0.5, 1.0, 1.0
        accel = rng.uniform(2.0, 2.6)
        brake = rng.uniform(2.4, 3.0)
        v = rng.uniform(10.0, 12.0) if cruise is None else float(cruise)
        v = min(v, (d - rest0 - rest1 - 2.0 * tau - 1.0) / (1.0 / accel + 1.0 / brake))
        t1 = rest0
        t2 = t1 + v / accel
        t4 = d - rest1 - tau
        t3 = t4 - v / brake
        speed = _Ramps(np.array([t1, t2, t3, t4]), np.full(4, tau), np.array([accel, -accel, -brake, brake]))
        # Turns while the car is at speed: window from mid-acceleration to mid-braking.
        w0, w1 = 0.5 * (t1 + t2), 0.5 * (t3 + t4)
        starts, amps, durs = [], [], []
        t = w0
        tau_turn = 1.0
        heading = 0.0
        while True:
            # Random side, but turn back towards +x once the heading strays: the path never loops onto itself.
            side = rng.choice([-1.0, 1.0]) if abs(heading) < np.deg2rad(30.0) else -np.sign(heading)
            dpsi = np.deg2rad(rng.uniform(50.0, 85.0)) * side
            rate = min(lat_max / v, 0.45)
            plateau = max(abs(dpsi) / rate, 0.5)
            if t + plateau + tau_turn > w1:
                break
            starts += [t, t + plateau]
            amps += [dpsi / plateau, -dpsi / plateau]
            durs += [tau_turn, tau_turn]
            heading += dpsi
            t += plateau + tau_turn + rng.uniform(3.0, 8.0)
        if not starts:
            # Short drives: one turn squeezed into the window (higher yaw rate).
            plateau = max(w1 - w0 - tau_turn, 0.5)
            dpsi = np.deg2rad(rng.uniform(40.0, 60.0)) * rng.choice([-1.0, 1.0])
            starts, amps, durs = [w0, w0 + plateau], [dpsi / plateau, -dpsi / plateau], [tau_turn, tau_turn]
        yaw = _Ramps(np.array(starts), np.array(durs), np.array(amps))
        self.cruise_speed_mps = v
        return speed, yaw

    def _build_knots(self) -> None:
        n = int(np.ceil(self.duration_s / _KNOT_DT_S))
        self._knot_t_s = np.linspace(0.0, self.duration_s, n + 1)
        a, b = self._knot_t_s[:-1], self._knot_t_s[1:]
        step = 500  # knots per call: the ramp evaluation is (knots x ramps in progress), keep it small
        inc = np.concatenate([self._integrate_velocity(a[i:i + step], b[i:i + step]) for i in range(0, n, step)])
        self._knot_xy = np.concatenate([np.zeros((1, 2)), np.cumsum(inc, axis=0)])
        self.path_length_m = float(self._speed.integral2(np.array(self.duration_s)))

    def _integrate_velocity(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(N,2) integral of the planar velocity over [a, b] (8-point Gauss-Legendre)."""
        half = 0.5 * (b - a)
        ts = 0.5 * (a + b)[:, None] + half[:, None] * _GL_X[None, :]
        v = self._speed.integral(ts)
        psi = self._yaw_rate.integral(ts)
        vx = np.einsum("nk,k->n", v * np.cos(psi), _GL_W)
        vy = np.einsum("nk,k->n", v * np.sin(psi), _GL_W)
        return np.stack([vx, vy], axis=-1) * half[:, None]

    # ------------------------------------------------------------------ time helpers
    def _t_s(self, t_ns: np.ndarray | int) -> np.ndarray:
        t = np.asarray(t_ns, dtype=np.int64) - np.int64(self.t0_ns)
        return np.clip(t.astype(np.float64) / NS_PER_S, 0.0, self.duration_s)

    def _attitude(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """yaw, pitch, roll and their first and second time derivatives."""
        v, a, j, snap = self._speed.integral(t), self._speed.value(t), self._speed.d1(t), self._speed.d2(t)
        w, wd, wdd = self._yaw_rate.value(t), self._yaw_rate.d1(t), self._yaw_rate.d2(t)
        yaw = self._yaw_rate.integral(t)
        kp = -PITCH_PER_ACCEL_RAD
        pitch, pitch_d, pitch_dd = kp * a, kp * j, kp * snap
        k = ROLL_PER_LATERAL_ACCEL_RAD
        roll, roll_d = k * v * w, k * (a * w + v * wd)
        roll_dd = k * (j * w + 2.0 * a * wd + v * wdd)
        return yaw, w, wd, pitch, pitch_d, pitch_dd, roll, roll_d, roll_dd

    # ------------------------------------------------------------------ public API
    def position_world_m(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,3) body origin in the world (z = 0: the body origin stays on the ground plane)."""
        t = np.atleast_1d(self._t_s(t_ns))
        k = np.clip(np.searchsorted(self._knot_t_s, t, side="right") - 1, 0, len(self._knot_t_s) - 2)
        xy = self._knot_xy[k] + self._integrate_velocity(self._knot_t_s[k], t)
        return np.concatenate([xy, np.zeros((len(t), 1))], axis=1)

    def world_T_body(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,4,4) float64 pose of the body in the world."""
        t = np.atleast_1d(self._t_s(t_ns))
        yaw, _, _, pitch, _, _, roll, _, _ = self._attitude(t)
        out = np.zeros((len(t), 4, 4))
        out[:, :3, :3] = _rot_zyx(yaw, pitch, roll)
        out[:, :3, 3] = self.position_world_m(t_ns)
        out[:, 3, 3] = 1.0
        return out

    def speed_mps(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,) forward speed of the body origin (m/s, >= 0)."""
        return np.maximum(self._speed.integral(np.atleast_1d(self._t_s(t_ns))), 0.0)

    def distance_m(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,) distance travelled along the path since the start (m)."""
        return self._speed.integral2(np.atleast_1d(self._t_s(t_ns)))

    def yaw_rate_radps(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,) heading rate about world z (rad/s, positive = left turn)."""
        return self._yaw_rate.value(np.atleast_1d(self._t_s(t_ns)))

    def velocity_world_mps(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,3) velocity of the body origin in the world frame."""
        t = np.atleast_1d(self._t_s(t_ns))
        v, psi = self._speed.integral(t), self._yaw_rate.integral(t)
        return np.stack([v * np.cos(psi), v * np.sin(psi), np.zeros_like(v)], axis=-1)

    def velocity_body_mps(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,3) velocity of the body origin expressed in the body frame."""
        r = self.world_T_body(t_ns)[:, :3, :3]
        return np.einsum("nji,nj->ni", r, self.velocity_world_mps(t_ns))

    def acceleration_world_mps2(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,3) kinematic acceleration of the body origin in the world frame (no gravity)."""
        t = np.atleast_1d(self._t_s(t_ns))
        v, a = self._speed.integral(t), self._speed.value(t)
        psi, w = self._yaw_rate.integral(t), self._yaw_rate.value(t)
        c, s = np.cos(psi), np.sin(psi)
        return np.stack([a * c - v * w * s, a * s + v * w * c, np.zeros_like(v)], axis=-1)

    def angular_velocity_body_radps(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,3) angular velocity of the body w.r.t. the world, expressed in the body frame (gyro truth)."""
        t = np.atleast_1d(self._t_s(t_ns))
        _, w, _, p, pd, _, r, rd, _ = self._attitude(t)
        return np.stack([rd - w * np.sin(p),
                         pd * np.cos(r) + w * np.cos(p) * np.sin(r),
                         w * np.cos(p) * np.cos(r) - pd * np.sin(r)], axis=-1)

    def angular_acceleration_body_radps2(self, t_ns: np.ndarray | int) -> np.ndarray:
        """(N,3) time derivative of `angular_velocity_body_radps` (for IMU lever-arm terms)."""
        t = np.atleast_1d(self._t_s(t_ns))
        _, w, wd, p, pd, pdd, r, rd, rdd = self._attitude(t)
        sp, cp, sr, cr = np.sin(p), np.cos(p), np.sin(r), np.cos(r)
        x = rdd - wd * sp - w * cp * pd
        y = pdd * cr - pd * sr * rd + wd * cp * sr - w * sp * pd * sr + w * cp * cr * rd
        z = wd * cp * cr - w * sp * pd * cr - w * cp * sr * rd - pdd * sr - pd * cr * rd
        return np.stack([x, y, z], axis=-1)

    def sample_times_ns(self, rate_hz: float) -> np.ndarray:
        """(N,) int64 evenly spaced main-clock times covering [t0_ns, t_end_ns] at rate_hz."""
        n = int(np.floor(self.duration_s * rate_hz)) + 1
        return self.t0_ns + np.round(np.arange(n) * (NS_PER_S / rate_hz)).astype(np.int64)
