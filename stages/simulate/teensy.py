"""Model of the Teensy coded-PPS firmware (``pps_clock.ino``): the edges it puts on each trigger line.

Every number of the protocol comes from a ``schemas.rig.PpsProtocol`` (argument ``protocol``, default the
firmware's ``PpsProtocol()``); the values below are those defaults (block 256 s, codes 0..6, 5 ms tick).

Main clock
    ``t_ns`` (int64 ns) is *defined by the Teensy's output edges*: every PPS line rises exactly at
    ``s * 1e9`` ns main time for main second ``s``. Second 0 is the first coded PPS after ``START``
    (``ppsIndex = 1``) and second ``s`` carries ``ppsIndex = (s + 1) mod block_s``. The RTC-to-output software
    latency of ``loop()`` and the Teensy crystal's error on the ticks are therefore absorbed into the
    definition (they are a few µs / a few ppm) and every tick is exactly ``tick_ms`` of main time.

Coding (``k = ppsIndex`` when ``ppsIndex <= max_code``: k = 1..6 at s = 0..5, then k = 0..6 at s = 255..261
mod 256; the first run has no k = 0 because nothing precedes second 0)
    * ``EVENT``, ``LIDAR``: one pulse per second, ``wide_base + k * wide_step`` (20 + 10 k) ms wide when
      coded, else ``base_pulse`` (10) ms.
    * ``IMU``, ``RGB_1HZ``: a ``base_pulse`` ms pulse; when coded, a second one rising
      ``split_rise_base + k * split_rise_step`` (30 + 10 k) ms after the PPS.
    * ``RGB_L``: the ``trigger_hz`` (100 Hz) FLIR trigger, high ``trigger_high_ms`` (5 ms) of each period,
      restarted (phase-locked) at each PPS.

Faults
    * ``missed_seconds``: the output pulses of that second never appear on the PPS lines (EVENT, LIDAR, IMU,
      RGB_1HZ). The counter still follows the RTC seconds, so later seconds keep
      ``ppsIndex = (s + 1) mod 256``. RGB_L keeps running: its IntervalTimer is free-running and only
      *restarted* by a PPS, and with exact ticks its phase is unchanged.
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

from schemas.rig import PpsProtocol
from schemas.units import NS_PER_MS, NS_PER_S

logger = logging.getLogger(__name__)

DEFAULT_PROTOCOL = PpsProtocol()
K_PLAIN = -1
K_SPURIOUS = -2

PPS_LINES = ("EVENT", "LIDAR", "IMU", "RGB_1HZ")
WIDE_LINES = ("EVENT", "LIDAR")
SPLIT_LINES = ("IMU", "RGB_1HZ")
TRIGGER_LINE = "RGB_L"
LINES = (*PPS_LINES, TRIGGER_LINE)


def check_protocol(protocol: PpsProtocol) -> None:
    """ValueError (naming the field) when `protocol` is not one the firmware could emit.

    Every width and rise offset lies on the tick; a second's pulses end before the next second; the split pair
    does not overlap; the trigger period is a whole number of ticks that divides the second.
    """
    p = protocol
    if p.tick_ms <= 0 or p.block_s <= p.max_code + 1 or p.max_code < 0:
        raise ValueError(f"pps: tick_ms={p.tick_ms} must be > 0 and max_code={p.max_code} in 0..block_s-2 "
                         f"(block_s={p.block_s})")
    for name in ("base_pulse_ms", "wide_base_ms", "wide_step_ms", "split_rise_base_ms", "split_rise_step_ms",
                 "trigger_high_ms"):
        value = getattr(p, name)
        if value <= 0 or value % p.tick_ms:
            raise ValueError(f"pps.{name}={value} must be a positive multiple of tick_ms={p.tick_ms}")
    if p.wide_base_ms + p.max_code * p.wide_step_ms >= 1000:
        raise ValueError(f"pps: the widest coded pulse ({p.wide_base_ms} + {p.max_code} * {p.wide_step_ms} ms) "
                         "must be shorter than 1 s")
    if p.split_rise_base_ms <= p.base_pulse_ms or (
            p.split_rise_base_ms + p.max_code * p.split_rise_step_ms + p.base_pulse_ms >= 1000):
        raise ValueError(f"pps: the split pair's second pulse (rising {p.split_rise_base_ms} + k * "
                         f"{p.split_rise_step_ms} ms) must start after the first ({p.base_pulse_ms} ms) ends and "
                         "end within the second")
    period_ms, rest = divmod(1000, p.trigger_hz) if p.trigger_hz > 0 else (0, 1)
    if rest or period_ms % p.tick_ms or not 0 < p.trigger_high_ms < period_ms:
        raise ValueError(f"pps: trigger_hz={p.trigger_hz} must divide 1000 ms into whole ticks of {p.tick_ms} ms, "
                         f"and trigger_high_ms={p.trigger_high_ms} must be shorter than its period")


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


def pps_index(second: np.ndarray | int, protocol: PpsProtocol = DEFAULT_PROTOCOL) -> np.ndarray:
    """ppsIndex (the firmware's counter value, mod block_s) emitted at main second(s) ``second`` (>= 0)."""
    return np.mod(np.asarray(second, dtype=np.int64) + 1, protocol.block_s)


def code_of_second(second: np.ndarray | int, protocol: PpsProtocol = DEFAULT_PROTOCOL) -> np.ndarray:
    """(N,) int8 code k of each main second (>= 0): ppsIndex when it is <= max_code, else -1 (plain).

    The first run (s = 0..5) has k = 1..6; each later run starts with the wrap marker k = 0 (s = 255 mod 256).
    """
    idx = pps_index(second, protocol)
    return np.where(idx <= protocol.max_code, idx, K_PLAIN).astype(np.int8)


def wide_width_ns(k: np.ndarray, protocol: PpsProtocol = DEFAULT_PROTOCOL) -> np.ndarray:
    """(N,) int64 width of the EVENT/LIDAR pulse for codes ``k`` (-1 plain): wide_base + k * wide_step ms
    (20 + 10 k), else base_pulse ms (10)."""
    k = np.asarray(k, dtype=np.int64)
    coded = (protocol.wide_base_ms + k * protocol.wide_step_ms) * NS_PER_MS
    return np.where(k >= 0, coded, protocol.base_pulse_ms * NS_PER_MS).astype(np.int64)


def split_interval_ns(k: np.ndarray, protocol: PpsProtocol = DEFAULT_PROTOCOL) -> np.ndarray:
    """(N,) int64 interval from the first to the second rising edge of a coded split pulse:
    split_rise_base + k * split_rise_step ms (30 + 10 k)."""
    k = np.asarray(k, dtype=np.int64)
    return ((protocol.split_rise_base_ms + k * protocol.split_rise_step_ms) * NS_PER_MS).astype(np.int64)


def _seconds(t_start_ns: int, t_end_ns: int, pad_s: int) -> np.ndarray:
    first = max(0, -(-t_start_ns // NS_PER_S) - pad_s)
    last = (t_end_ns - 1) // NS_PER_S
    return np.arange(first, last + 1, dtype=np.int64)


def _line_pulses(line: str, seconds: np.ndarray, protocol: PpsProtocol
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    k = code_of_second(seconds, protocol)
    t0 = seconds * NS_PER_S
    if line in WIDE_LINES:
        return t0, t0 + wide_width_ns(k, protocol), seconds, k
    if line in SPLIT_LINES:
        coded = k >= 0
        t2 = t0[coded] + split_interval_ns(k[coded], protocol)
        rise = np.concatenate([t0, t2])
        second = np.concatenate([seconds, seconds[coded]])
        kk = np.concatenate([k, k[coded]])
        return rise, rise + protocol.base_pulse_ms * NS_PER_MS, second, kk
    raise ValueError(f"unknown PPS line {line!r}; expected one of {PPS_LINES}")


def _trigger_pulses(seconds: np.ndarray, protocol: PpsProtocol
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    period_ns = NS_PER_S // protocol.trigger_hz
    j = np.arange(protocol.trigger_hz, dtype=np.int64)
    rise = (seconds[:, None] * NS_PER_S + j[None, :] * period_ns).ravel()
    second = np.repeat(seconds, j.size)
    high_ns = protocol.trigger_high_ms * NS_PER_MS
    return rise, rise + high_ns, second, np.full(rise.size, K_PLAIN, dtype=np.int8)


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
    protocol: PpsProtocol = DEFAULT_PROTOCOL,
) -> dict[str, LineEdges]:
    """Pulses on every Teensy line (``LINES``) with rise in ``[t_start_ns, t_end_ns)`` main ns.

    missed_seconds: main seconds whose PPS pulses never appear (RGB_L keeps running, see module doc).
    spurious_edges_ns: {line: (M,) int64 rise times} of extra ``spurious_width_ns`` pulses (k = -2).
    protocol: the coded-PPS protocol (``check_protocol`` refuses one the firmware could not emit).
    """
    check_protocol(protocol)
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
        if line == TRIGGER_LINE:
            pulses = _trigger_pulses(seconds, protocol)
        else:
            pulses = _line_pulses(line, pps_seconds, protocol)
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
