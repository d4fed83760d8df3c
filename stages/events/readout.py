"""Sample times: when the filter bank is read out (int64 main-clock ns).

- `readout: lidar` (default): for each LiDAR scan, the left RGB frame nearest the scan's reference time, and the
  sample is that frame's mid-exposure time (`t_ns` of the synced frame table). The reference time of a scan is
  its end (`last_t_ns`, the main time of its last mapped column: the deskew reference of the reference pipeline,
  REFERENCE_PIPELINE 4.6). Scans without a main time (no mapped column; scans recorded before the LiDAR's
  sync lock are mapped by clock sync and have one, possibly negative) or without an RGB frame
  within `max_pair_gap_ns` get no sample; two scans paired with the same frame get one sample (the first scan);
  both are counted.
- `readout: rate`: the grid ``k * 1e9 / rate_hz`` ns on the main clock (k integer), from the first to the last
  event of the camera (`RateGrid`, generated as the events arrive: the span is known only at the end).

`Samples` merges the output samples with the MP4-preview samples (every left RGB frame) in time order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas.units import NS_PER_S

OUTPUT, PREVIEW = 0, 1


@dataclass(frozen=True)
class SampleTable:
    """Output sample times with their pairing: t_ns (S,) int64 sorted; rgb_frame, lidar_scan (S,) int64 (-1 none)."""

    t_ns: np.ndarray
    rgb_frame: np.ndarray
    lidar_scan: np.ndarray

    @staticmethod
    def empty() -> SampleTable:
        """No samples."""
        z = np.zeros(0, dtype=np.int64)
        return SampleTable(z, z, z)

    def __len__(self) -> int:
        return int(self.t_ns.size)


def nearest(sorted_t: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N,) int64 index into non-decreasing `sorted_t` of the element nearest each of `t` (ties: the earlier)."""
    sorted_t = np.asarray(sorted_t, dtype=np.int64)
    t = np.asarray(t, dtype=np.int64)
    if sorted_t.size == 0:
        return np.full(t.size, -1, dtype=np.int64)
    j = np.clip(np.searchsorted(sorted_t, t), 1, max(sorted_t.size - 1, 1))
    lo = j - 1
    if sorted_t.size == 1:
        return np.zeros(t.size, dtype=np.int64)
    return np.where(np.abs(sorted_t[j] - t) < np.abs(t - sorted_t[lo]), j, lo).astype(np.int64)


def lidar_samples(scan: np.ndarray, scan_ref_ns: np.ndarray, scan_has_time: np.ndarray, frame: np.ndarray,
                  frame_t_ns: np.ndarray, max_gap_ns: int) -> tuple[SampleTable, dict[str, int]]:
    """Samples of `readout: lidar` (module docstring) and the counts of scans left out.

    scan, scan_ref_ns: (L,) int64 scan numbers and reference main times (negative before main second 0: scans
    recorded before the Ouster's sync lock are mapped too); scan_has_time: (L,) bool, the scan has mapped columns
    (clock sync's `n_mapped_columns > 0`); frame, frame_t_ns: (F,) int64 left-RGB frame indices and mid-exposure
    main times (any order).
    """
    order = np.argsort(frame_t_ns, kind="stable")
    ft, fi = np.asarray(frame_t_ns, np.int64)[order], np.asarray(frame, np.int64)[order]
    ref = np.asarray(scan_ref_ns, np.int64)
    has_time = np.asarray(scan_has_time, dtype=bool)
    j = nearest(ft, ref)
    ok = has_time & (j >= 0)
    gap = np.where(ok, np.abs(ft[np.maximum(j, 0)] - ref) if ft.size else 0, np.iinfo(np.int64).max)
    paired = ok & (gap <= max_gap_ns)
    t = ft[j[paired]] if ft.size else np.zeros(0, np.int64)
    rgb = fi[j[paired]] if ft.size else np.zeros(0, np.int64)
    scans = np.asarray(scan, np.int64)[paired]
    o = np.argsort(t, kind="stable")
    t, rgb, scans = t[o], rgb[o], scans[o]
    first = np.ones(t.size, dtype=bool)
    first[1:] = t[1:] != t[:-1]
    counts = {"scans": int(ref.size), "scans_without_time": int((~has_time).sum()),
              "scans_without_rgb_frame": int((has_time & ~paired).sum()),
              "scans_sharing_a_frame": int((~first).sum())}
    return SampleTable(t[first], rgb[first], scans[first]), counts


@dataclass
class RateGrid:
    """The `readout: rate` grid round(k * period) (ns), from the first event on (`start`, then `peek` / `pop`)."""

    rate_hz: float
    _next: int | None = None
    _k: int = 0

    @property
    def period_ns(self) -> float:
        """Grid period (ns, float: 1e9 / rate_hz need not be whole)."""
        return NS_PER_S / self.rate_hz

    def start(self, t_first_ns: int) -> None:
        """Begin at the first grid time >= the first event time."""
        k = int(np.ceil(t_first_ns / self.period_ns))
        while round(k * self.period_ns) < t_first_ns:
            k += 1
        self._k = k
        self._next = round(k * self.period_ns)

    def peek(self) -> int | None:
        """The next grid time (None before `start`)."""
        return self._next

    def pop(self) -> int:
        """The next grid time, consumed."""
        assert self._next is not None
        t = self._next
        self._k += 1
        self._next = round(self._k * self.period_ns)
        return t


@dataclass
class Samples:
    """Merged, time-ordered output and preview samples. `peek()` -> next time or None; `pop()` -> (t, kind, i).

    `i` indexes the output `SampleTable` (or is the grid count for `rate`) / the preview frame list.
    """

    output: SampleTable
    preview_t_ns: np.ndarray
    grid: RateGrid | None = None
    _i: int = 0
    _j: int = 0
    _g: int = 0
    _t_last_ns: int | None = field(default=None)

    def start(self, t_first_ns: int) -> None:
        """The first event time is known (starts a rate grid)."""
        if self.grid is not None and self.grid.peek() is None:
            self.grid.start(t_first_ns)

    def stop(self, t_last_ns: int) -> None:
        """The stream has ended at `t_last_ns`: a rate grid ends there."""
        self._t_last_ns = t_last_ns

    def _next_output(self) -> int | None:
        if self.grid is not None:
            t = self.grid.peek()
            if t is None or (self._t_last_ns is not None and t > self._t_last_ns):
                return None
            return t
        return int(self.output.t_ns[self._i]) if self._i < len(self.output) else None

    def _next_preview(self) -> int | None:
        return int(self.preview_t_ns[self._j]) if self._j < self.preview_t_ns.size else None

    def peek(self) -> int | None:
        """The next sample time, or None when none is left (for now: a rate grid waits for `start`)."""
        a, b = self._next_output(), self._next_preview()
        if a is None:
            return b
        return a if b is None or a <= b else b

    def pop(self) -> tuple[int, int, int]:
        """(t_ns, OUTPUT or PREVIEW, index) of the next sample, consumed."""
        a, b = self._next_output(), self._next_preview()
        if a is not None and (b is None or a <= b):
            if self.grid is not None:
                self._g += 1
                return self.grid.pop(), OUTPUT, self._g - 1
            self._i += 1
            return a, OUTPUT, self._i - 1
        assert b is not None
        self._j += 1
        return b, PREVIEW, self._j - 1
