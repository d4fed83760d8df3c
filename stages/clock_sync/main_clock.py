"""One sensor's map to the main clock, with bounded, flagged extrapolation and no exceptions per sample.

`MainClock.map` maps (N,) int64 device ns through the smoothed `kalman.ClockFit` (with `map_kernel.map_fit`,
bit-identical to `ClockFit.map`): inside the pulse span by
interpolating the smoothed state, up to `max_extrapolation_ns` outside it with the end state (flagged
`extrapolated`); samples farther out, or marked invalid by the caller, are not mapped (`ok` False, `t_ns` -1).
Every stream of a sensor goes through this one function, so tables, LiDAR columns and events agree exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.clock_sync.kalman import ClockFit
from stages.clock_sync.map_kernel import map_fit

UNMAPPED_NS = -1


@dataclass(frozen=True)
class Mapped:
    """Main times of N samples: t_ns (N,) int64 (-1 where not ok), extrapolated (N,) bool, ok (N,) bool."""

    t_ns: np.ndarray
    extrapolated: np.ndarray
    ok: np.ndarray


@dataclass(frozen=True)
class MainClock:
    """A sensor's fitted clock (`name` is the sensor, or `host`) and its extrapolation bound (ns)."""

    name: str
    fit: ClockFit
    max_extrapolation_ns: int

    def map(self, t_dev_ns: np.ndarray, valid: np.ndarray | None = None) -> Mapped:
        """Map (N,) int64 device ns; `valid` (N,) bool marks samples that have a device time at all."""
        d = np.asarray(t_dev_ns, dtype=np.int64)
        ok = self.fit.in_range(d, self.max_extrapolation_ns)
        if valid is not None:
            ok &= np.asarray(valid, dtype=bool)
        t_ns = np.full(d.shape, UNMAPPED_NS, dtype=np.int64)
        extrapolated = np.zeros(d.shape, dtype=bool)
        if ok.all():
            t_ns, extrapolated = map_fit(self.fit, d)
        elif ok.any():
            t_ns[ok], extrapolated[ok] = map_fit(self.fit, d[ok])
        return Mapped(t_ns, extrapolated, ok)

    def map_coarse(self, t_dev_ns: np.ndarray) -> np.ndarray:
        """(N,) int64 main ns with the end state however far outside the span (coarse use only, no bound)."""
        d = np.asarray(t_dev_ns, dtype=np.int64)
        if d.size == 0:
            return d.copy()
        lo, hi = self.span_ns()
        far = max(lo - int(d.min()), int(d.max()) - hi, 0)
        return self.fit.map(d, far)[0]

    def span_ns(self) -> tuple[int, int]:
        """(first, last) device ns of the pulses the fit is based on."""
        return int(self.fit.t_dev_ns[0]), int(self.fit.t_dev_ns[-1])


def coarse_main_ns(
    t_dev_ns: np.ndarray, ref_dev_ns: np.ndarray, ref_host_ns: np.ndarray, host: MainClock
) -> np.ndarray:
    """(N,) int64 coarse main ns of device times via host reference pairs (ms accuracy, for coded-PPS anchoring).

    ref_dev_ns, ref_host_ns: (M,) int64 pairs relating the device clock to the host clock (e.g. a message's
    last sample time and its record time), interpolated linearly (centred before float math); the host time
    then goes through the host fit, extrapolating as far as needed (coarse use only).
    """
    d = np.asarray(ref_dev_ns, dtype=np.int64)
    h = np.asarray(ref_host_ns, dtype=np.int64)
    order = np.argsort(d, kind="stable")
    d, h = d[order], h[order]
    d0, h0 = int(d[0]), int(h[0])
    x = (np.asarray(t_dev_ns, dtype=np.int64) - d0).astype(np.float64)
    host_ns = h0 + np.rint(np.interp(x, (d - d0).astype(np.float64), (h - h0).astype(np.float64))).astype(np.int64)
    return host.map_coarse(host_ns)
