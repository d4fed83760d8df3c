"""A trajectory on the main clock: SE(3) interpolation of poses and interpolation of body-frame velocities.

Poses are `world_T_body` (4x4 float64, maps body points to world); the body frame is the rig's (x forward,
y left, z up); times are int64 main-clock ns. Between two knots the pose moves along the SE(3) geodesic
`T_i exp(s log(T_i^-1 T_{i+1}))`, s in [0, 1]. Velocities are body-frame (m/s, rad/s), linear between knots.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import OctoError
from schemas.units import NS_PER_S
from stages.odometry.se3 import inv, se3_exp, se3_log, so3_log


@dataclass(frozen=True)
class Trajectory:
    """Knots: t_ns (N,) int64 strictly increasing; world_T_body (N,4,4) float64; optional body velocities
    linear_mps (N,3) / angular_radps (N,3) float64 (else derived from the poses, `body_velocities`)."""

    t_ns: np.ndarray
    world_T_body: np.ndarray
    linear_mps: np.ndarray | None = None
    angular_radps: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.t_ns)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise OctoError(f"trajectory needs >= 2 strictly increasing knot times, got {t.size} knots")
        if self.world_T_body.shape != (t.size, 4, 4):
            raise OctoError(f"trajectory poses have shape {self.world_T_body.shape}, expected ({t.size}, 4, 4)")

    @property
    def span_ns(self) -> tuple[int, int]:
        """[first, last] knot time (int64 main ns), inclusive."""
        return int(self.t_ns[0]), int(self.t_ns[-1])

    def _locate(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t_ns, np.int64).reshape(-1)
        lo, hi = self.span_ns
        bad = (t < lo) | (t > hi)
        if bad.any():
            first = int(t[bad][0])
            raise OctoError(f"trajectory asked at t_ns={first} ({int(bad.sum())} times) outside its span "
                            f"[{lo}, {hi}] main ns; ask inside the odometry span (api.trajectory_span)")
        i = np.clip(np.searchsorted(self.t_ns, t, side="right") - 1, 0, self.t_ns.size - 2)
        s = (t - self.t_ns[i]).astype(np.float64) / (self.t_ns[i + 1] - self.t_ns[i]).astype(np.float64)
        return i, s

    def poses_at(self, t_ns: np.ndarray) -> np.ndarray:
        """(M,) int64 main ns -> (M,4,4) world_T_body, SE(3)-interpolated (OctoError outside the span)."""
        i, s = self._locate(t_ns)
        rel = inv(self.world_T_body[:-1]) @ self.world_T_body[1:]
        xi = se3_log(rel)
        return np.asarray(self.world_T_body[i] @ se3_exp(xi[i] * s[:, None]))

    def velocities_at(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M,) int64 main ns -> body linear (M,3) m/s and angular (M,3) rad/s velocity, linear between knots."""
        lin, ang = self.knot_velocities()
        i, s = self._locate(t_ns)
        w = s[:, None]
        return (1 - w) * lin[i] + w * lin[i + 1], (1 - w) * ang[i] + w * ang[i + 1]

    def knot_velocities(self) -> tuple[np.ndarray, np.ndarray]:
        """Body velocities at the knots: the stored ones, else `body_velocities` of the poses."""
        if self.linear_mps is not None and self.angular_radps is not None:
            return self.linear_mps, self.angular_radps
        return body_velocities(self.t_ns, self.world_T_body)


def body_velocities(t_ns: np.ndarray, world_T_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame linear (N,3) m/s and angular (N,3) rad/s velocity at each knot.

    Central differences on the SE(3) geodesic: the twists of T_i^-1 T_{i+1} per second, averaged over the two
    intervals around a knot weighted by the other interval's length (one-sided at the ends). The linear part is
    the body-frame velocity of the body origin, R^T dp/dt (the translation of the log is not: it is exact only
    for constant twist), so it is computed from the translation directly."""
    dt = np.diff(t_ns).astype(np.float64) / NS_PER_S
    rel = inv(world_T_body[:-1]) @ world_T_body[1:]
    ang_iv = so3_log(rel[:, :3, :3]) / dt[:, None]
    dp_world = np.diff(world_T_body[:, :3, 3], axis=0) / dt[:, None]
    n = t_ns.size
    ang = np.empty((n, 3))
    lin_world = np.empty((n, 3))
    ang[0], ang[-1] = ang_iv[0], ang_iv[-1]
    lin_world[0], lin_world[-1] = dp_world[0], dp_world[-1]
    if n > 2:
        a, b = dt[:-1, None], dt[1:, None]
        ang[1:-1] = (b * ang_iv[:-1] + a * ang_iv[1:]) / (a + b)
        lin_world[1:-1] = (b * dp_world[:-1] + a * dp_world[1:]) / (a + b)
    lin = np.einsum("nji,nj->ni", world_T_body[:, :3, :3], lin_world)
    return lin, ang
