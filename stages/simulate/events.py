"""ESIM-style event-camera model: per-pixel contrast thresholds crossed by interpolated log intensity.

Feed successive renders of log intensity to `EventSimulator.step`. Between two renders (t0, L0) and
(t1, L1) each pixel's log intensity is taken as the straight line from L0 to L1. The pixel keeps a
reference level R. Every level R + k*C_on (rising) or R - k*C_off (falling) that the line crosses emits
one ON (or OFF) event at the interpolated crossing time, so one interval can give many events per pixel,
and R moves to the last level crossed. As in ESIM, an event less than `refractory_ns` after the pixel's
previous emitted event is dropped, but R still moves. Poisson background-noise events (uniform in time
and pixels, random polarity) are added and flagged `is_noise`; they change neither R nor the refractory
state.

Log intensity is `log_intensity(I) = log(LOG_EPS + I)` (see `log_intensity`) for linear intensity I >= 0.

Event times are int64 ns in the clock of the `t_ns` values passed in, rounded to the nearest ns.
Quantising them to the camera's whole microseconds (EVT3) in the device clock is the caller's job.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)

LOG_EPS = 1e-3
"""Epsilon in `log(LOG_EPS + intensity)`: keeps black pixels finite (ESIM's value for [0, 1] images)."""

MIN_CONTRAST = 0.01
"""Per-pixel thresholds drawn below this are clipped to it (ESIM's minimum contrast threshold)."""

_NEVER_NS = -(2**62)  # "no event yet" refractory sentinel; t - _NEVER_NS cannot overflow int64


def log_intensity(intensity: np.ndarray, eps: float = LOG_EPS) -> np.ndarray:
    """`log(eps + intensity)` as float32; intensity is (H, W) linear, >= 0 (usually in [0, 1])."""
    return np.log(np.float64(eps) + np.asarray(intensity, dtype=np.float64)).astype(np.float32)


@dataclass(frozen=True)
class EventBatch:
    """Events, sorted by (t_ns, y, x, p, is_noise).

    t_ns: (N,) int64 ns; x, y: (N,) uint16 px; p: (N,) uint8, 1 = ON, 0 = OFF; is_noise: (N,) bool.
    """

    t_ns: np.ndarray
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray
    is_noise: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @classmethod
    def empty(cls) -> EventBatch:
        """A batch with no events."""
        return cls(
            t_ns=np.empty(0, np.int64),
            x=np.empty(0, np.uint16),
            y=np.empty(0, np.uint16),
            p=np.empty(0, np.uint8),
            is_noise=np.empty(0, bool),
        )


class EventSimulator:
    """Turns a sequence of log-intensity renders into events (see the module docstring for the model).

    Thresholds C_on, C_off ~ Normal(mean, contrast_sigma) are drawn once per pixel from `rng` and clipped
    to `MIN_CONTRAST`. `noise_rate_hz_per_px` is the background-noise rate per pixel (both polarities).
    The output depends only on the constructor arguments, the state of `rng` and the renders.
    """

    def __init__(
        self,
        width: int,
        height: int,
        rng: np.random.Generator,
        contrast_on_mean: float = 0.2,
        contrast_off_mean: float = 0.2,
        contrast_sigma: float = 0.03,
        refractory_ns: int = 100_000,
        noise_rate_hz_per_px: float = 0.1,
    ) -> None:
        if not (0 < width <= 65535 and 0 < height <= 65535):
            raise ValueError(f"sensor size {width}x{height} px is invalid: width and height must be 1..65535")
        if min(contrast_on_mean, contrast_off_mean) < MIN_CONTRAST or contrast_sigma < 0:
            raise ValueError(
                f"contrast means ({contrast_on_mean}, {contrast_off_mean}) must be >= {MIN_CONTRAST} "
                f"and contrast_sigma ({contrast_sigma}) >= 0"
            )
        if refractory_ns < 0 or noise_rate_hz_per_px < 0:
            raise ValueError(
                f"refractory_ns ({refractory_ns}) and noise_rate_hz_per_px ({noise_rate_hz_per_px}) "
                "must be >= 0"
            )
        self.width = int(width)
        self.height = int(height)
        self.refractory_ns = int(refractory_ns)
        self.noise_rate_hz_per_px = float(noise_rate_hz_per_px)
        self._rng = rng
        n_px = self.width * self.height
        self._c_on = np.maximum(rng.normal(contrast_on_mean, contrast_sigma, n_px), MIN_CONTRAST)
        self._c_off = np.maximum(rng.normal(contrast_off_mean, contrast_sigma, n_px), MIN_CONTRAST)
        self._ref = np.zeros(n_px)  # reference log level per pixel
        self._log_prev = np.zeros(n_px)  # log intensity of the previous render
        self._t_prev_ns: int | None = None  # None until the first render
        self._last_event_ns = np.full(n_px, _NEVER_NS, np.int64)

    @property
    def contrast_on(self) -> np.ndarray:
        """(H, W) float64 per-pixel ON thresholds (a copy)."""
        return self._c_on.reshape(self.height, self.width).copy()

    @property
    def contrast_off(self) -> np.ndarray:
        """(H, W) float64 per-pixel OFF thresholds (a copy)."""
        return self._c_off.reshape(self.height, self.width).copy()

    def step(self, log_intensity: np.ndarray, t_ns: int) -> EventBatch:
        """Events in (previous t_ns, t_ns] for the render `log_intensity` (H, W) float at `t_ns` (int ns).

        The first call only sets the reference levels and returns an empty batch. `t_ns` must increase.
        """
        frame = np.asarray(log_intensity)
        if frame.shape != (self.height, self.width) or not np.issubdtype(frame.dtype, np.floating):
            raise ValueError(
                f"log_intensity has shape {frame.shape} dtype {frame.dtype}; expected ({self.height}, "
                f"{self.width}) float (use log_intensity(intensity))"
            )
        if not np.all(np.isfinite(frame)):
            raise ValueError("log_intensity holds NaN or inf; compute it as log(LOG_EPS + intensity)")
        log_now = frame.astype(np.float64).ravel()
        t_now = int(t_ns)
        if self._t_prev_ns is None:
            self._ref = log_now.copy()
            self._log_prev = log_now
            self._t_prev_ns = t_now
            return EventBatch.empty()
        t0_ns = self._t_prev_ns
        dt_ns = t_now - t0_ns
        if dt_ns <= 0:
            raise ValueError(f"render time {t_now} ns does not increase (previous {t0_ns} ns)")

        sig_pix, sig_t, sig_p = self._crossings(self._log_prev, log_now, t0_ns, dt_ns)
        noise_pix, noise_t, noise_p = self._noise(t0_ns, dt_ns)
        self._log_prev = log_now
        self._t_prev_ns = t_now

        pix = np.concatenate([sig_pix, noise_pix])
        t_all = np.concatenate([sig_t, noise_t])
        p_all = np.concatenate([sig_p, noise_p])
        is_noise = np.concatenate([np.zeros(sig_pix.size, bool), np.ones(noise_pix.size, bool)])
        order = np.lexsort((is_noise, p_all, pix, t_all))
        pix = pix[order]
        return EventBatch(
            t_ns=t_all[order],
            x=(pix % self.width).astype(np.uint16),
            y=(pix // self.width).astype(np.uint16),
            p=p_all[order],
            is_noise=is_noise[order],
        )

    def _crossings(
        self, log_prev: np.ndarray, log_now: np.ndarray, t0_ns: int, dt_ns: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Threshold crossings in one interval: (pixel index int64, t_ns int64, p uint8), after refractory."""
        ref = self._ref
        # A crossing needs |log_now - ref| >= C; only those candidate pixels are worked on.
        cand = np.flatnonzero((log_now - ref >= self._c_on) | (ref - log_now >= self._c_off))
        l0, l1, r = log_prev[cand], log_now[cand], ref[cand]
        rising = l1 > l0
        # Rising: levels ref + k*c_on in (l0, l1]; falling (or flat): ref - k*c_off in [l1, l0).
        step = np.where(rising, self._c_on[cand], self._c_off[cand])
        sign = np.where(rising, 1.0, -1.0)
        k_first = np.maximum(1.0, np.floor(sign * (l0 - r) / step) + 1.0)
        k_last = np.floor(sign * (l1 - r) / step)
        n = np.maximum(k_last - k_first + 1.0, 0.0).astype(np.int64)
        sel = np.flatnonzero(n)
        if sel.size == 0:
            empty = np.empty(0, np.int64)
            return empty, empty, np.empty(0, np.uint8)

        n_act = n[sel]
        starts = np.cumsum(n_act) - n_act
        loc = np.repeat(sel, n_act)  # index into the candidate arrays, one per event
        rank = np.arange(loc.size) - np.repeat(starts, n_act)
        level = r[loc] + sign[loc] * (k_first[loc] + rank) * step[loc]
        frac = (level - l0[loc]) / (l1[loc] - l0[loc])
        offset_ns = np.clip(np.rint(frac * dt_ns), 1, dt_ns).astype(np.int64)
        t_ev = np.int64(t0_ns) + offset_ns
        p_ev = rising[loc].astype(np.uint8)
        pix = cand[loc]
        active = cand[sel]
        ref[active] = r[sel] + sign[sel] * k_last[sel] * step[sel]

        keep = self._refractory(active, n_act, starts, t_ev)
        return pix[keep], t_ev[keep], p_ev[keep]

    def _refractory(
        self, active: np.ndarray, n_act: np.ndarray, starts: np.ndarray, t_ev: np.ndarray
    ) -> np.ndarray:
        """Keep mask for candidate events grouped per pixel in time order; updates the last-event times.

        Loops over the event rank within a pixel (vectorised over pixels), never over pixels.
        """
        if self.refractory_ns == 0:
            self._last_event_ns[active] = t_ev[starts + n_act - 1]
            return np.ones(t_ev.size, bool)
        order = np.argsort(-n_act, kind="stable")
        neg_counts = -n_act[order]
        first = starts[order]
        last = self._last_event_ns[active[order]]
        keep = np.zeros(t_ev.size, bool)
        for r in range(int(-neg_counts[0])):
            m = int(np.searchsorted(neg_counts, -r, side="left"))  # pixels with more than r events
            idx = first[:m] + r
            t_r = t_ev[idx]
            ok = t_r - last[:m] >= self.refractory_ns
            keep[idx] = ok
            last[:m] = np.where(ok, t_r, last[:m])
        self._last_event_ns[active[order]] = last
        return keep

    def _noise(self, t0_ns: int, dt_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Poisson background events in (t0_ns, t0_ns + dt_ns]: (pixel index int64, t_ns int64, p uint8)."""
        n_px = self.width * self.height
        lam = self.noise_rate_hz_per_px * n_px * dt_ns * 1e-9
        count = int(self._rng.poisson(lam)) if lam > 0 else 0
        pix = self._rng.integers(0, n_px, count, dtype=np.int64)
        t_ev = np.int64(t0_ns) + 1 + self._rng.integers(0, dt_ns, count, dtype=np.int64)
        p_ev = self._rng.integers(0, 2, count, dtype=np.uint8)
        return pix, t_ev, p_ev
