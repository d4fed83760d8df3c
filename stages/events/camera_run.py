"""One event camera's stream through the representation, in bounded chunks: order, rectify, denoise, bank, readout.

Per chunk of CD events on the main clock (any chunking gives the same output, tests check it):

1. times are made non-decreasing (an event earlier than one before it is moved to that time and counted
   `out_of_order_events`; the decoder's streams are ordered, so this is a guard);
2. each pixel goes through the rectification table (`rectify.PixelMap`); events landing outside the image are
   counted `outside_image_events` and dropped;
3. the background-activity filter (`denoise`) drops isolated events (counted `denoise_removed_events`); with
   truth, its decisions are scored (`noise_truth`);
4. the surviving events update the filter bank (`filter_bank`) up to each sample time, and the bank is read
   out there. A sample at time t includes every event with time <= t: a readout waits until an event later than
   t has been seen (or the stream has ended), so events at t in the next chunk are not missed.

Memory: the bank, the filter's timestamp map and the table (all sized by the sensor) plus one chunk.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np

from schemas.units import NS_PER_MS
from stages.events.denoise import BackgroundActivityFilter
from stages.events.filter_bank import FilterBank
from stages.events.noise_truth import DenoiseScore, NoiseTruth
from stages.events.params import EventsParams
from stages.events.readout import OUTPUT, Samples
from stages.events.rectify import PixelMap


@dataclass(frozen=True)
class EventChunk:
    """A chunk of CD events: t_ns (N,) int64 main ns; x, y (N,) uint16 raw sensor px; p (N,) uint8 (1 = ON);
    t_us (N,) int64 sensor µs (for matching truth) or None."""

    t_ns: np.ndarray
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray
    t_us: np.ndarray | None = None


class FrameSink(Protocol):
    """Receives readouts: z is the (C, H, W) float64 bank state at t_ns."""

    def output(self, index: int, t_ns: int, z: np.ndarray, events_since: int, in_span: bool) -> None: ...

    def preview(self, index: int, t_ns: int, z: np.ndarray) -> None: ...


@dataclass
class CameraCounts:
    """What happened to one camera's events and samples (manifest counts)."""

    events: int = 0
    out_of_order_events: int = 0
    outside_image_events: int = 0
    denoise_removed_events: int = 0
    bank_events: int = 0
    output_frames: int = 0
    preview_frames: int = 0
    samples_before_events: int = 0
    samples_after_events: int = 0
    t_first_ns: int | None = None
    t_last_ns: int | None = None

    def as_dict(self) -> dict[str, int | None]:
        """JSON-able."""
        return asdict(self)


class CameraRun:
    """State of one camera's pass (see the module docstring); `feed` chunks, then `finish`."""

    def __init__(self, pmap: PixelMap, raw_size: tuple[int, int], params: EventsParams, samples: Samples,
                 sink: FrameSink, truth: NoiseTruth | None = None) -> None:
        self.pmap, self.params, self.samples, self.sink, self.truth = pmap, params, samples, sink, truth
        self.raw_w, self.raw_h = raw_size
        self.bank = FilterBank(pmap.width * pmap.height, np.asarray(params.tau_ms) * NS_PER_MS, params.alpha)
        grid_w, grid_h = (pmap.width, pmap.height) if params.denoise_space == "rectified" else raw_size
        self.baf = (BackgroundActivityFilter(grid_w, grid_h, params.denoise_window_px, params.denoise_window_ns)
                    if params.denoise else None)
        self.score = DenoiseScore() if truth is not None else None
        self.counts = CameraCounts()
        self._t_max: int | None = None
        self._since = 0

    @property
    def state_bytes(self) -> int:
        """Bytes of per-pixel state (bank + filter map + table): bounded by the sensor size."""
        return self.bank.nbytes + (self.baf.nbytes if self.baf else 0) + int(self.pmap.lut.nbytes)

    def feed(self, chunk: EventChunk) -> None:
        """Process one chunk of events (stream order)."""
        n = int(chunk.t_ns.size)
        if n == 0:
            return
        t = np.asarray(chunk.t_ns, dtype=np.int64)
        mono = np.maximum.accumulate(t)
        if self._t_max is not None:
            mono = np.maximum(mono, self._t_max)
        self.counts.out_of_order_events += int(np.count_nonzero(mono != t))
        t = mono
        if self._t_max is None:
            self.counts.t_first_ns = int(t[0])
            self.samples.start(int(t[0]))
        self._t_max = int(t[-1])
        self.counts.events += n

        x = np.asarray(chunk.x, dtype=np.int64)
        y = np.asarray(chunk.y, dtype=np.int64)
        in_sensor = (x < self.raw_w) & (y < self.raw_h)
        raw = np.where(in_sensor, y * self.raw_w + x, 0)
        rect = np.where(in_sensor, self.pmap.lut[raw], -1).astype(np.int32)
        inside = rect >= 0
        self.counts.outside_image_events += int(n - np.count_nonzero(inside))
        keep = inside
        if self.baf is not None:
            on_grid = rect if self.params.denoise_space == "rectified" else np.where(in_sensor, raw, -1)
            survived = self.baf(t, on_grid)
            reached = inside if self.params.denoise_space == "rectified" else in_sensor
            if self.truth is not None and self.score is not None and chunk.t_us is not None:
                is_noise, matched = self.truth.labels(chunk.t_us, chunk.x, chunk.y, chunk.p)
                self.score.add(is_noise[reached], matched[reached], survived[reached])
            keep = inside & survived
            self.counts.denoise_removed_events += int(np.count_nonzero(inside & ~survived))
        tk, pk, polk = t[keep], rect[keep], np.asarray(chunk.p, dtype=np.uint8)[keep]
        self.counts.bank_events += int(tk.size)

        pos = 0
        while (ts := self.samples.peek()) is not None and ts < self._t_max:
            cut = int(np.searchsorted(tk, ts, side="right"))
            self._update(tk[pos:cut], pk[pos:cut], polk[pos:cut])
            pos = cut
            self._emit()
        self._update(tk[pos:], pk[pos:], polk[pos:])

    def _update(self, t: np.ndarray, pix: np.ndarray, pol: np.ndarray) -> None:
        if t.size:
            self.bank.update(t, pix, pol)
            self._since += int(t.size)

    def _emit(self) -> None:
        ts, kind, index = self.samples.pop()
        z = self.bank.readout(ts).reshape(self.bank.channels, self.pmap.height, self.pmap.width)
        if kind == OUTPUT:
            first, last = self.counts.t_first_ns, self.counts.t_last_ns
            before = first is None or ts < first
            after = last is not None and ts > last
            self.counts.samples_before_events += int(before)
            self.counts.samples_after_events += int(after)
            self.sink.output(index, ts, z, self._since, not (before or after))
            self._since = 0
            self.counts.output_frames += 1
        else:
            self.sink.preview(index, ts, z)
            self.counts.preview_frames += 1

    def finish(self) -> CameraCounts:
        """The stream has ended: read out the remaining samples (a rate grid stops at the last event)."""
        if self._t_max is not None:
            self.counts.t_last_ns = self._t_max
            self.samples.stop(self._t_max)
        while self.samples.peek() is not None:
            self._emit()
        return self.counts


def run_camera(chunks: Iterable[EventChunk], pmap: PixelMap, raw_size: tuple[int, int], params: EventsParams,
               samples: Samples, sink: FrameSink, truth: NoiseTruth | None = None) -> CameraRun:
    """Feed every chunk through a `CameraRun` and finish it; returns the run (counts, score)."""
    run = CameraRun(pmap, raw_size, params, samples, sink, truth)
    for chunk in chunks:
        run.feed(chunk)
    run.finish()
    return run
