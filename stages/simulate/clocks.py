"""Device clock models: exact, invertible main-clock <-> device-clock maps for the simulator's truth.

A ``DeviceClock`` is piecewise linear through knots every ``knot_step_ns`` of main time (1 s by default):
its rate is ``1 + skew`` with the skew (ppm) doing a random walk of ``drift_ppm_per_sqrt_s`` per sqrt(second),
clipped to +-100 ppm. Knots are int64 in both clocks, so the maps are exact and deterministic given the seed;
``to_main(to_device(t))`` returns ``t`` within 1 ns. Outside the knot span the end segments are extended.

``PulseLockedClock`` models the Ouster in SYNC_PULSE_IN mode (see ``stages.clock_sync.pulses.ouster_pulses``):
free running on its oscillator until the first sync pulse, then at every detected pulse its timestamp is set
to the nearest whole second of its running value, and between pulses it advances on the oscillator.

``host_record_latency_ns`` is the heavy-tailed delay from a device sample to the host's bag record time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from schemas.units import NS_PER_S

logger = logging.getLogger(__name__)

MAX_SKEW_PPM = 100.0


@dataclass(frozen=True)
class ClockParams:
    """Parameters of one device clock.

    offset_ns: device time at main time 0. skew_ppm: initial rate error (device runs 1 + skew*1e-6 fast),
    |skew| <= 100 ppm. drift_ppm_per_sqrt_s: random-walk step of the skew. jitter_ns: std (ns) of edge
    capture.
    """

    offset_ns: int
    skew_ppm: float
    drift_ppm_per_sqrt_s: float
    jitter_ns: float

    def __post_init__(self) -> None:
        if abs(self.skew_ppm) > MAX_SKEW_PPM:
            raise ValueError(f"skew_ppm={self.skew_ppm} exceeds +-{MAX_SKEW_PPM} ppm; use a smaller skew")
        if self.drift_ppm_per_sqrt_s < 0 or self.jitter_ns < 0:
            raise ValueError(
                f"drift_ppm_per_sqrt_s={self.drift_ppm_per_sqrt_s} and jitter_ns={self.jitter_ns} "
                "must be >= 0"
            )


# Per-sensor defaults. Device epochs are "time since the device booted" (minutes to hours) except the host,
# which is the OS clock in Unix-epoch ns. Jitter: event trigger input 5 µs, FLIR line/trigger 20 µs,
# VectorNav SyncIn 10 µs, Ouster sync-pulse input 10 µs; the host's error is its record latency instead.
# "lidar" is the Ouster's free-running oscillator; its timestamps come from ``PulseLockedClock`` on top of it.
DEFAULT_CLOCKS: dict[str, ClockParams] = {
    "event_camera_0": ClockParams(754_321_987_000, 37.0, 0.002, 5_000.0),
    "event_camera_1": ClockParams(761_002_113_000, -22.0, 0.002, 5_000.0),
    "cam0": ClockParams(3_600_123_456_789, 12.0, 0.002, 20_000.0),
    "cam1": ClockParams(3_598_777_000_123, -8.0, 0.002, 20_000.0),
    "imu": ClockParams(905_004_321_000, 15.0, 0.002, 10_000.0),
    "lidar": ClockParams(120_250_000_000, -30.0, 0.002, 10_000.0),
    "host": ClockParams(1_760_000_123_456_789_000, 4.0, 0.02, 0.0),
}


def interp_knots(x: np.ndarray, xk: np.ndarray, yk: np.ndarray) -> np.ndarray:
    """Piecewise-linear map of int64 `x` through increasing int64 knots (xk, yk), extended beyond the ends.

    Differences are formed in int64 before the float slope, so absolute ns keep their precision; the result is
    rounded to int64 ns. This is how truth clock maps (`knots()`, truth/clocks/*) are to be evaluated.
    """
    x = np.asarray(x, dtype=np.int64)
    j = np.clip(np.searchsorted(xk, x, side="right") - 1, 0, xk.size - 2)
    slope = (yk[j + 1] - yk[j]).astype(np.float64) / (xk[j + 1] - xk[j]).astype(np.float64)
    return yk[j] + np.rint((x - xk[j]).astype(np.float64) * slope).astype(np.int64)


class KnotClock:
    """A clock map given by its knots: (t_dev_ns, t_ns) int64, both increasing, piecewise linear between them and
    extended beyond the ends (`interp_knots`). The truth clock maps (`truth/clocks/<name>`) are read back as this."""

    def __init__(self, t_dev_ns: np.ndarray, t_ns: np.ndarray) -> None:
        self._d = np.asarray(t_dev_ns, dtype=np.int64)
        self._t = np.asarray(t_ns, dtype=np.int64)
        if self._d.shape != self._t.shape or self._d.size < 2:
            raise ValueError(f"clock knots need two equal-length arrays of >= 2 values, got {self._d.shape} "
                             f"and {self._t.shape}")

    def knots(self) -> tuple[np.ndarray, np.ndarray]:
        """Truth table: (t_dev_ns, t_ns) int64 knot arrays, both increasing."""
        return self._d.copy(), self._t.copy()

    def to_device(self, t_ns: np.ndarray) -> np.ndarray:
        """Main-clock int64 ns -> device-clock int64 ns (vectorised)."""
        return interp_knots(t_ns, self._t, self._d)

    def to_main(self, t_dev_ns: np.ndarray) -> np.ndarray:
        """Device-clock int64 ns -> main-clock int64 ns (inverse of ``to_device`` within 1 ns)."""
        return interp_knots(t_dev_ns, self._d, self._t)


class DeviceClock(KnotClock):
    """Piecewise-linear device clock over main times ``[t_start_ns, t_end_ns]`` (extended linearly beyond)."""

    def __init__(
        self,
        params: ClockParams,
        seed: int,
        t_start_ns: int,
        t_end_ns: int,
        knot_step_ns: int = NS_PER_S,
    ) -> None:
        if t_end_ns <= t_start_ns:
            raise ValueError(f"t_end_ns={t_end_ns} must be greater than t_start_ns={t_start_ns}")
        if knot_step_ns <= 0:
            raise ValueError(f"knot_step_ns={knot_step_ns} must be positive")
        self.params = params
        self.knot_step_ns = int(knot_step_ns)
        i0 = int(np.floor_divide(t_start_ns, knot_step_ns))
        i1 = int(-np.floor_divide(-t_end_ns, knot_step_ns))
        idx = np.arange(i0, max(i1, i0 + 1) + 1, dtype=np.int64)
        self._t = idx * self.knot_step_ns
        rng = np.random.default_rng(seed)
        step_s = self.knot_step_ns / NS_PER_S
        steps = rng.normal(0.0, params.drift_ppm_per_sqrt_s * np.sqrt(step_s), idx.size - 1)
        skew = np.clip(
            params.skew_ppm + np.concatenate([[0.0], np.cumsum(steps[:-1])]), -MAX_SKEW_PPM, MAX_SKEW_PPM
        )
        self._skew_ppm = skew
        extra = np.concatenate([[0.0], np.cumsum(skew * 1e-6 * self.knot_step_ns)])
        # Anchor so that the device time at main 0 is offset_ns (knot at 0 when 0 is inside the span).
        j0 = int(np.clip(-i0, 0, idx.size - 1))
        extra -= extra[j0] + skew[min(j0, skew.size - 1)] * 1e-6 * float(0 - self._t[j0])
        self._d = params.offset_ns + self._t + np.rint(extra).astype(np.int64)
        if np.any(np.diff(self._d) <= 0):
            raise ValueError("device clock knots are not increasing; check skew_ppm and knot_step_ns")

    def skew_ppm(self, t_ns: np.ndarray) -> np.ndarray:
        """(N,) float64 rate error (ppm) of the segment containing each main time."""
        j = np.clip(
            np.searchsorted(self._t, np.asarray(t_ns, dtype=np.int64), side="right") - 1,
            0,
            self._skew_ppm.size - 1,
        )
        return self._skew_ppm[j]

    def observe_edges(self, t_ns: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Device times (int64 ns) at which the device captures edges at main times ``t_ns``, with jitter."""
        t_dev = self.to_device(t_ns)
        if self.params.jitter_ns == 0:
            return t_dev
        return t_dev + np.rint(rng.normal(0.0, self.params.jitter_ns, t_dev.shape)).astype(np.int64)


class PulseLockedClock:
    """Ouster timestamp clock in SYNC_PULSE_IN mode, built on a free-running oscillator (a ``DeviceClock``, or
    its truth knots as a ``KnotClock``).

    pulse_t_ns: (P,) int64 main times at which the sensor detects the sync pulses (edge + jitter), increasing.
    pulse_second: (P,) int64 main second of each pulse. Before the first pulse the timestamp is the
    oscillator's; at pulse 0 it snaps to N0 = round(osc / 1 s) whole seconds and at pulse j to
    ``(pulse_second[j] + second_offset) * 1e9`` (the nearest whole second while skew * gap << 0.5 s).
    """

    def __init__(self, oscillator: KnotClock, pulse_t_ns: np.ndarray, pulse_second: np.ndarray) -> None:
        self.oscillator = oscillator
        self._p = np.asarray(pulse_t_ns, dtype=np.int64)
        self._s = np.asarray(pulse_second, dtype=np.int64)
        if self._p.size == 0 or self._p.size != self._s.size:
            raise ValueError(
                f"pulse_t_ns ({self._p.size}) and pulse_second ({self._s.size}) must be equal, non-empty"
            )
        if np.any(np.diff(self._p) <= 0) or np.any(np.diff(self._s) <= 0):
            raise ValueError("pulse_t_ns and pulse_second must be strictly increasing")
        self._osc_p = oscillator.to_device(self._p)
        n0 = int(np.rint(self._osc_p[0] / NS_PER_S))
        self.second_offset = n0 - int(self._s[0])
        self._dev_p = (self._s + self.second_offset) * NS_PER_S

    @property
    def lock_t_ns(self) -> int:
        """Main time of the first (locking) pulse."""
        return int(self._p[0])

    def to_device(self, t_ns: np.ndarray) -> np.ndarray:
        """Main-clock int64 ns -> Ouster timestamp int64 ns."""
        t = np.asarray(t_ns, dtype=np.int64)
        osc = self.oscillator.to_device(t)
        j = np.searchsorted(self._p, t, side="right") - 1
        jj = np.clip(j, 0, None)
        locked = self._dev_p[jj] + (osc - self._osc_p[jj])
        return np.where(j >= 0, locked, osc)

    def to_main(self, t_dev_ns: np.ndarray) -> np.ndarray:
        """Ouster timestamp (after lock) -> main int64 ns; in the <=skew*1s overlaps after a snap the later
        pulse segment is taken."""
        d = np.asarray(t_dev_ns, dtype=np.int64)
        j = np.clip(np.searchsorted(self._dev_p, d, side="right") - 1, 0, None)
        return self.oscillator.to_main(self._osc_p[j] + (d - self._dev_p[j]))

    def time_status(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TimeStatus of polls at main times ``t_ns``: (timestamp_time int64 ns, sync_pulse_locked bool)."""
        t = np.asarray(t_ns, dtype=np.int64)
        return self.to_device(t), t >= self._p[0]


def host_record_latency_ns(
    n: int,
    rng: np.random.Generator,
    median_ms: float = 3.0,
    sigma: float = 0.5,
    tail_prob: float = 0.02,
    tail_ms: tuple[float, float] = (10.0, 60.0),
) -> np.ndarray:
    """(n,) int64 ns delays from a device sample to its bag record time (USB/serial + OS scheduling).

    Lognormal with the given median and log-sigma; a fraction ``tail_prob`` gets an extra uniform
    ``tail_ms`` delay (scheduler stalls), giving a heavy tail of tens of ms.
    """
    if n < 0 or not 0.0 <= tail_prob <= 1.0:
        raise ValueError(f"n={n} must be >= 0 and tail_prob={tail_prob} within [0, 1]")
    lat_ms = median_ms * np.exp(rng.normal(0.0, sigma, n))
    stall = rng.random(n) < tail_prob
    lat_ms = lat_ms + np.where(stall, rng.uniform(tail_ms[0], tail_ms[1], n), 0.0)
    return np.rint(lat_ms * 1e6).astype(np.int64)
