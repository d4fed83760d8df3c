"""Model of the Teensy coded-PPS firmware (``pps_clock.ino``): the edges it puts on each trigger line.

Main clock
    ``t_ns`` (int64 ns) is *defined by the Teensy's output edges*: every PPS line rises exactly at
    ``s * 1e9`` ns main time for main second ``s``. Second 0 is the first coded PPS after ``START``
    (``ppsIndex = 1``) and second ``s`` carries ``ppsIndex = (s + 1) mod 256``. The RTC-to-output software
    latency of ``loop()`` and the Teensy crystal's error on the 5 ms ticks are therefore absorbed into the
    definition (they are a few µs / a few ppm) and every tick is exactly 5 ms of main time.

Coding (``k = ppsIndex`` when ``ppsIndex <= 6``: k = 1..6 at s = 0..5, then k = 0..6 at s = 255..261 mod 256;
the first run has no k = 0 because nothing precedes second 0)
    * ``EVENT``, ``LIDAR``: one pulse per second, 20 + 10 k ms wide when coded, else 10 ms.
    * ``IMU``, ``RGB_1HZ``: a 10 ms pulse; when coded, a second 10 ms pulse rising 30 + 10 k ms after the PPS.
    * ``RGB_L``: the 100 Hz FLIR trigger, rising every 10 ms and high 5 ms, restarted (phase-locked) at each
      PPS.

Faults
    * ``missed_seconds``: the output pulses of that second never appear on the PPS lines (EVENT, LIDAR, IMU,
      RGB_1HZ). The counter still follows the RTC seconds, so later seconds keep
      ``ppsIndex = (s + 1) mod 256``. RGB_L keeps running: its IntervalTimer is free-running and only
      *restarted* by a PPS, and with exact 5 ms ticks its phase is unchanged.
    * ``spurious_edges_ns``: per line, rise times (main ns) of extra short pulses between PPS pulses
      (``spurious_width_ns`` wide); they must fall in a low gap of that line.

Pulses are listed when their rise lies in ``[t_start_ns, t_end_ns)``; a fall may lie past ``t_end_ns``.
``t_start_ns`` may be negative: the recording starts before the first PPS; nothing is emitted before second 0.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000
TICK_NS = 5 * NS_PER_MS
BLOCK_S = 256
MAX_CODE = 6
K_PLAIN = -1
K_SPURIOUS = -2

PPS_LINES = ("EVENT", "LIDAR", "IMU", "RGB_1HZ")
WIDE_LINES = ("EVENT", "LIDAR")
SPLIT_LINES = ("IMU", "RGB_1HZ")
TRIGGER_LINE = "RGB_L"
LINES = (*PPS_LINES, TRIGGER_LINE)

PLAIN_WIDTH_NS = 2 * TICK_NS
TRIGGER_PERIOD_NS = 2 * TICK_NS
TRIGGER_HIGH_NS = TICK_NS


@dataclass(frozen=True)
class LineEdges:
    """Pulses on one line, sorted by rise.

    rise_ns, fall_ns: (N,) int64 main-clock ns. second: (N,) int64 main second of the PPS the pulse belongs to
    (for spurious pulses the second they fall in). k: (N,) int8 code (0..6), -1 plain, -2 spurious.
    """

    rise_ns: np.ndarray
    fall_ns: np.ndarray
    second: np.ndarray
    k: np.ndarray

    @property
    def width_ns(self) -> np.ndarray:
        """(N,) int64 pulse widths."""
        return self.fall_ns - self.rise_ns


def pps_index(second: np.ndarray | int) -> np.ndarray:
    """ppsIndex (uint8 counter value) emitted at main second(s) ``second`` (>= 0)."""
    return np.mod(np.asarray(second, dtype=np.int64) + 1, BLOCK_S)


def code_of_second(second: np.ndarray | int) -> np.ndarray:
    """(N,) int8 code k of each main second (>= 0): ppsIndex when it is <= 6, else -1 (plain).

    The first run (s = 0..5) has k = 1..6; each later run starts with the wrap marker k = 0 (s = 255 mod 256).
    """
    idx = pps_index(second)
    return np.where(idx <= MAX_CODE, idx, K_PLAIN).astype(np.int8)


def wide_width_ns(k: np.ndarray) -> np.ndarray:
    """(N,) int64 width of the EVENT/LIDAR pulse for codes ``k`` (-1 plain): 20 + 10 k ms, else 10 ms."""
    k = np.asarray(k, dtype=np.int64)
    return np.where(k >= 0, (4 + 2 * k) * TICK_NS, PLAIN_WIDTH_NS).astype(np.int64)


def split_interval_ns(k: np.ndarray) -> np.ndarray:
    """(N,) int64 interval from the first to the second rising edge of a coded split pulse: 30 + 10 k ms."""
    return ((6 + 2 * np.asarray(k, dtype=np.int64)) * TICK_NS).astype(np.int64)


def _seconds(t_start_ns: int, t_end_ns: int, pad_s: int) -> np.ndarray:
    first = max(0, -(-t_start_ns // NS_PER_S) - pad_s)
    last = (t_end_ns - 1) // NS_PER_S
    return np.arange(first, last + 1, dtype=np.int64)


def _line_pulses(line: str, seconds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    k = code_of_second(seconds)
    t0 = seconds * NS_PER_S
    if line in WIDE_LINES:
        return t0, t0 + wide_width_ns(k), seconds, k
    if line in SPLIT_LINES:
        coded = k >= 0
        t2 = t0[coded] + split_interval_ns(k[coded])
        rise = np.concatenate([t0, t2])
        second = np.concatenate([seconds, seconds[coded]])
        kk = np.concatenate([k, k[coded]])
        return rise, rise + PLAIN_WIDTH_NS, second, kk
    raise ValueError(f"unknown PPS line {line!r}; expected one of {PPS_LINES}")


def _trigger_pulses(seconds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    j = np.arange(NS_PER_S // TRIGGER_PERIOD_NS, dtype=np.int64)
    rise = (seconds[:, None] * NS_PER_S + j[None, :] * TRIGGER_PERIOD_NS).ravel()
    second = np.repeat(seconds, j.size)
    return rise, rise + TRIGGER_HIGH_NS, second, np.full(rise.size, K_PLAIN, dtype=np.int8)


def _add_spurious(
    line: str,
    pulses: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    spurious_rise_ns: np.ndarray,
    width_ns: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rise, fall, second, k = pulses
    sp_rise = np.sort(np.asarray(spurious_rise_ns, dtype=np.int64))
    sp_fall = sp_rise + width_ns
    order = np.argsort(rise, kind="stable")
    r_sorted, f_sorted = rise[order], fall[order]
    # A spurious [a, b) overlaps a real pulse [r, f) iff the last real pulse rising before b falls after a.
    j = np.searchsorted(r_sorted, sp_fall, side="left") - 1
    overlap = (j >= 0) & (f_sorted[np.clip(j, 0, None)] > sp_rise)
    if overlap.any():
        bad = int(sp_rise[np.argmax(overlap)])
        raise ValueError(
            f"spurious pulse on line {line} at rise {bad} ns (width {width_ns} ns) overlaps a real pulse; "
            "place spurious pulses in the low gap between pulses"
        )
    return (
        np.concatenate([rise, sp_rise]),
        np.concatenate([fall, sp_fall]),
        np.concatenate([second, np.floor_divide(sp_rise, NS_PER_S)]),
        np.concatenate([k, np.full(sp_rise.size, K_SPURIOUS, dtype=np.int8)]),
    )


def teensy_edges(
    t_start_ns: int,
    t_end_ns: int,
    missed_seconds: Iterable[int] = (),
    spurious_edges_ns: Mapping[str, np.ndarray] | None = None,
    spurious_width_ns: int = NS_PER_MS,
) -> dict[str, LineEdges]:
    """Pulses on every Teensy line (``LINES``) with rise in ``[t_start_ns, t_end_ns)`` main ns.

    missed_seconds: main seconds whose PPS pulses never appear (RGB_L keeps running, see module doc).
    spurious_edges_ns: {line: (M,) int64 rise times} of extra ``spurious_width_ns`` pulses (k = -2).
    """
    if t_end_ns <= t_start_ns:
        raise ValueError(f"t_end_ns={t_end_ns} must be greater than t_start_ns={t_start_ns}")
    spurious = dict(spurious_edges_ns or {})
    unknown = set(spurious) - set(LINES)
    if unknown:
        raise ValueError(f"spurious_edges_ns has unknown lines {sorted(unknown)}; expected names in {LINES}")
    # Start one second early: that second's later pulses (code edge, RGB_L) may rise after t_start.
    seconds = _seconds(int(t_start_ns), int(t_end_ns), pad_s=1)
    missed = np.asarray(sorted(set(int(s) for s in missed_seconds)), dtype=np.int64)
    pps_seconds = seconds[~np.isin(seconds, missed)]
    out: dict[str, LineEdges] = {}
    for line in LINES:
        pulses = _trigger_pulses(seconds) if line == TRIGGER_LINE else _line_pulses(line, pps_seconds)
        if line in spurious:
            pulses = _add_spurious(line, pulses, spurious[line], int(spurious_width_ns))
        rise, fall, second, k = pulses
        keep = (rise >= t_start_ns) & (rise < t_end_ns)
        order = np.argsort(rise[keep], kind="stable")
        out[line] = LineEdges(
            rise_ns=rise[keep][order].astype(np.int64),
            fall_ns=fall[keep][order].astype(np.int64),
            second=second[keep][order].astype(np.int64),
            k=k[keep][order].astype(np.int8),
        )
    logger.debug(
        "teensy edges %s..%s ns: %s", t_start_ns, t_end_ns, {n: e.rise_ns.size for n, e in out.items()}
    )
    return out
