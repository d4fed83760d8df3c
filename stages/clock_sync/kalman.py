"""Affine device->main clock fit per sensor: filterpy Kalman filter forward, RTS smoother backward.

Model (the paper's appendix, reparametrised for precision). With int64 references ``t_dev_ref_ns`` (the
first pulse's device time) and ``t_ref_ns`` (its main time), ``tau = (t_dev - t_dev_ref) * 1e-9`` s and the
measurement ``z = ((t - t_ref) - (t_dev - t_dev_ref)) * 1e-9`` s, both differences formed in int64 before any
float math. The state ``x = [offset_s, skew]`` gives ``z = offset_s + skew * tau``, i.e.
``t = t_ref + offset + (1 + skew) * tau``: the paper's ``b = t_ref + offset``, ``a = 1 + skew``,
``H = [1, tau]``. ``F = I``, ``Q_k = diag(q) * dt_k`` with ``dt_k`` the main-time step, ``x0 = [z0, 0]``
(a0 = 1), ``P0 = diag(p0)``. As the state holds only small remainders (ms and ppm), float64 stays far
below 1 ns. Mahalanobis gate: from pulse index ``gate_after`` on
(after that many pulses), an update with ``|y| / sqrt(S) > gate_sigma`` is skipped (prediction only) and the
pulse is flagged ``rejected``. The RTS pass (``filterpy.kalman.rts_smoother``) runs over every pulse.

``ClockFit.map`` interpolates the smoothed offset and skew linearly between pulses (the reference's
``map_events_to_global``) and uses the end state beyond the first/last pulse, up to ``max_extrapolation_ns``;
samples beyond that bound raise ``ValueError`` (filter them with ``ClockFit.in_range`` first).

Note ``skew`` is the main-clock rate per device second minus one, so the device's own rate error is about
``-skew`` (reported as ``skew_ppm_*`` in ``qa``).

Noise parameters are ``schemas.rig.ClockFilterParams`` (the one clock-filter type: measurement std ``r_std_s``,
``r_var_s2 = r_std_s ** 2``, and ``q_diag``): a sensor's own from rig.yaml (``sync.clock_filter``, the host's
``host_clock_filter``), else the paper's table ``KF_DEFAULTS`` for its sync kind (``sensor_filter``,
``host_filter``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from filterpy.kalman import KalmanFilter, rts_smoother

from schemas.rig import ClockFilterParams, SensorSpec
from schemas.units import NS_PER_S

logger = logging.getLogger(__name__)

DEFAULT_MAX_EXTRAPOLATION_NS = 10 * NS_PER_S


# The paper's Table (tab:kf-params), measurement std R^(1/2) in s; "lidar" is not in the paper (the reference fits
# no Ouster KF): it is set like the event cameras for the fit of the whole-second Ouster pulses.
KF_DEFAULTS: dict[str, ClockFilterParams] = {
    "imu": ClockFilterParams(1e-3, (1e-8, 1e-10)),
    "flir": ClockFilterParams(5e-3, (1e-10, 1e-13)),
    "event": ClockFilterParams(1e-5, (1e-10, 1e-13)),
    "system": ClockFilterParams(25e-3, (1e-6, 1e-9)),
    "lidar": ClockFilterParams(1e-5, (1e-10, 1e-13)),
}

# sync.kind in rig.yaml -> the row of the paper's table
FILTER_KIND = {
    "event_trigger": "event",
    "flir_line_status": "flir",
    "vectornav_syncin": "imu",
    "ouster_sync_pulse_in": "lidar",
    "host": "system",
}


def sensor_filter(sensor: SensorSpec) -> ClockFilterParams:
    """R and Q of a sensor: its rig.yaml `sync.clock_filter`, else the paper's defaults for its sync kind."""
    if sensor.sync.clock_filter is not None:
        return sensor.sync.clock_filter
    return KF_DEFAULTS[FILTER_KIND[sensor.sync.kind]]


def host_filter(spec: ClockFilterParams | None) -> ClockFilterParams:
    """R and Q of the host (bag record) clock: rig.yaml `host_clock_filter`, else the paper's system row."""
    return spec if spec is not None else KF_DEFAULTS["system"]


@dataclass(frozen=True)
class ClockFit:
    """Smoothed clock fit at the N pulses (sorted by device time).

    t_dev_ns, t_ns: (N,) int64 pulse device / main times. offset_s, skew: (N,) float64 smoothed state;
    offset_var_s2, skew_var: (N,) their variances. innovation_s, innovation_var_s2: (N,) forward-pass
    innovation and its variance S. rejected: (N,) bool gate rejections. t_dev_ref_ns, t_ref_ns: int
    references.
    """

    t_dev_ns: np.ndarray
    t_ns: np.ndarray
    offset_s: np.ndarray
    skew: np.ndarray
    offset_var_s2: np.ndarray
    skew_var: np.ndarray
    innovation_s: np.ndarray
    innovation_var_s2: np.ndarray
    rejected: np.ndarray
    t_dev_ref_ns: int
    t_ref_ns: int

    def in_range(
        self, t_dev_ns: np.ndarray, max_extrapolation_ns: int = DEFAULT_MAX_EXTRAPOLATION_NS
    ) -> np.ndarray:
        """(M,) bool: device times within ``max_extrapolation_ns`` of the pulse span."""
        d = np.asarray(t_dev_ns, dtype=np.int64)
        return (d >= self.t_dev_ns[0] - max_extrapolation_ns) & (
            d <= self.t_dev_ns[-1] + max_extrapolation_ns
        )

    def map(
        self, t_dev_ns: np.ndarray, max_extrapolation_ns: int = DEFAULT_MAX_EXTRAPOLATION_NS
    ) -> tuple[np.ndarray, np.ndarray]:
        """Device int64 ns -> (main int64 ns, extrapolated bool) for (M,) samples.

        Raises ValueError for samples farther than ``max_extrapolation_ns`` outside the pulse span.
        """
        d = np.asarray(t_dev_ns, dtype=np.int64)
        inside = self.in_range(d, max_extrapolation_ns)
        if not inside.all():
            bad = d[~inside]
            raise ValueError(
                f"{bad.size} device times (e.g. {int(bad[0])} ns) lie more than {max_extrapolation_ns} ns "
                f"outside the pulse span [{int(self.t_dev_ns[0])}, {int(self.t_dev_ns[-1])}] ns; "
                "drop them with ClockFit.in_range or raise max_extrapolation_ns"
            )
        tau_ns = d - self.t_dev_ref_ns
        knots_ns = self.t_dev_ns - self.t_dev_ref_ns
        extrapolated = (tau_ns < knots_ns[0]) | (tau_ns > knots_ns[-1])
        # Segment j and fraction in [0, 1]; outside the span the fraction clips to the end state.
        j = np.clip(np.searchsorted(knots_ns, tau_ns, side="right") - 1, 0, knots_ns.size - 2)
        span = np.diff(knots_ns).astype(np.float64)
        frac = np.clip((tau_ns - knots_ns[j]).astype(np.float64) / span[j], 0.0, 1.0)
        offset = self.offset_s[j] + frac * np.diff(self.offset_s)[j]
        skew = self.skew[j] + frac * np.diff(self.skew)[j]
        corr_ns = np.rint((offset + skew * (tau_ns.astype(np.float64) * 1e-9)) * NS_PER_S).astype(np.int64)
        return self.t_ref_ns + tau_ns + corr_ns, extrapolated

    def fitted_pulse_times(self) -> np.ndarray:
        """(N,) int64 main ns the smoothed state gives at each pulse."""
        return self.map(self.t_dev_ns)[0]

    def qa(self) -> dict[str, float | int]:
        """Sync QA: pulse and rejection counts, missed seconds, drift (ppm), innovation/residual RMS (ns)."""
        ok = ~self.rejected
        resid_ns = (self.t_ns - self.fitted_pulse_times()).astype(np.float64)
        d_main = float(self.t_ns[-1] - self.t_ns[0])
        d_dev = float(self.t_dev_ns[-1] - self.t_dev_ns[0])
        steps = np.rint(np.diff(self.t_ns) / NS_PER_S).astype(np.int64)
        innov = self.innovation_s[1:][ok[1:]] * NS_PER_S
        return {
            "n_pulses": int(self.t_ns.size),
            "n_rejected": int(self.rejected.sum()),
            "missed_seconds": int(np.clip(steps - 1, 0, None).sum()),
            "drift_ppm": (d_dev - d_main) / d_main * 1e6 if d_main > 0 else 0.0,
            "skew_ppm_min": float(-self.skew.max() * 1e6),
            "skew_ppm_max": float(-self.skew.min() * 1e6),
            "innovation_rms_ns": float(np.sqrt(np.mean(innov**2))) if innov.size else 0.0,
            "residual_rms_ns": float(np.sqrt(np.mean(resid_ns[ok] ** 2))) if ok.any() else 0.0,
            "residual_max_abs_ns": float(np.abs(resid_ns[ok]).max()) if ok.any() else 0.0,
        }


def fit_clock(
    t_dev_ns: np.ndarray,
    t_main_ns: np.ndarray,
    r_var_s2: float,
    q_diag: tuple[float, float],
    p0: tuple[float, float] = (1.0, 1e-6),
    gate_sigma: float = 5.0,
    gate_after: int = 30,
) -> ClockFit:
    """Fit the device->main map from (N,) int64 pulse device and main times (N >= 2, any order)."""
    d = np.asarray(t_dev_ns, dtype=np.int64)
    m = np.asarray(t_main_ns, dtype=np.int64)
    if d.shape != m.shape or d.ndim != 1:
        raise ValueError(f"t_dev_ns {d.shape} and t_main_ns {m.shape} must be 1-D of equal length")
    if d.size < 2:
        raise ValueError(f"need at least 2 pulses to fit a clock, got {d.size}; check the pulse decode")
    order = np.argsort(d, kind="stable")
    d, m = d[order], m[order]
    if np.any(np.diff(d) <= 0) or np.any(np.diff(m) <= 0):
        raise ValueError(
            "pulse device and main times must be strictly increasing together; "
            "drop duplicate or mis-assigned pulses first"
        )
    d_ref, m_ref = int(d[0]), int(m[0])
    tau_ns = d - d_ref
    tau = tau_ns.astype(np.float64) * 1e-9
    z = ((m - m_ref) - tau_ns).astype(np.float64) * 1e-9
    dt = np.concatenate([[1.0], np.diff(m).astype(np.float64) * 1e-9])
    q = np.diag(np.asarray(q_diag, dtype=np.float64))
    n = d.size

    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.array([[z[0]], [0.0]])
    kf.P = np.diag(np.asarray(p0, dtype=np.float64))
    kf.F = np.eye(2)
    kf.R = np.array([[float(r_var_s2)]])
    xs = np.zeros((n, 2))
    ps = np.zeros((n, 2, 2))
    innov = np.zeros(n)
    s_var = np.zeros(n)
    rejected = np.zeros(n, dtype=bool)
    for k in range(n):
        if k > 0:
            kf.Q = q * dt[k]
            kf.predict()
        h = np.array([[1.0, tau[k]]])
        y = z[k] - float((h @ kf.x)[0, 0])
        s = float((h @ kf.P @ h.T)[0, 0]) + float(r_var_s2)
        innov[k], s_var[k] = y, s
        if k >= gate_after and abs(y) > gate_sigma * np.sqrt(s):
            rejected[k] = True
        else:
            kf.update(np.array([[z[k]]]), H=h)
        xs[k] = kf.x[:, 0]
        ps[k] = kf.P
    fs = np.repeat(np.eye(2)[None], n, axis=0)
    qs = np.concatenate([q[None] * dt[1:, None, None], q[None]], axis=0)
    x_s, p_s, _, _ = rts_smoother(xs[:, :, None], ps, fs, qs)
    if rejected.any():
        logger.info(
            "clock fit: %d of %d pulses rejected by the %.1f-sigma gate", int(rejected.sum()), n, gate_sigma
        )
    return ClockFit(
        t_dev_ns=d,
        t_ns=m,
        offset_s=x_s[:, 0, 0].copy(),
        skew=x_s[:, 1, 0].copy(),
        offset_var_s2=p_s[:, 0, 0].copy(),
        skew_var=p_s[:, 1, 1].copy(),
        innovation_s=innov,
        innovation_var_s2=s_var,
        rejected=rejected,
        t_dev_ref_ns=d_ref,
        t_ref_ns=m_ref,
    )


def fit_clock_kind(t_dev_ns: np.ndarray, t_main_ns: np.ndarray, kind: str, **kwargs: Any) -> ClockFit:
    """``fit_clock`` with the ``KF_DEFAULTS[kind]`` R and Q (kind: imu, flir, event, system, lidar)."""
    if kind not in KF_DEFAULTS:
        raise ValueError(f"unknown clock filter kind {kind!r}; expected one of {sorted(KF_DEFAULTS)}")
    p = KF_DEFAULTS[kind]
    return fit_clock(t_dev_ns, t_main_ns, p.r_var_s2, p.q_diag, **kwargs)


def fit_host_clock(host_edge_ns: np.ndarray, t_main_ns: np.ndarray, **kwargs: Any) -> ClockFit:
    """Host (bag record) clock fit against the IMU pulses, as the paper's "system clock" filter.

    host_edge_ns: (N,) int64 host time of each assigned IMU pulse (``pulses.host_edge_times``; -1 = unseen,
    dropped); t_main_ns: (N,) int64 their main times. Uses R = (25 ms)^2, Q = [1e-6, 1e-9].
    """
    h = np.asarray(host_edge_ns, dtype=np.int64)
    m = np.asarray(t_main_ns, dtype=np.int64)
    if h.shape != m.shape:
        raise ValueError(f"host_edge_ns {h.shape} and t_main_ns {m.shape} must have equal length")
    seen = h >= 0
    return fit_clock_kind(h[seen], m[seen], "system", **kwargs)
