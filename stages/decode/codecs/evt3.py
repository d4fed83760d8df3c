"""Stateful Prophesee EVT 3.0 decoder (numba) with quarantine of corrupted sensor time.

Words are 16-bit little-endian, type code in bits [15:12]:

- ADDR_Y 0x0: [10:0] y, [11] system type (0 master / 1 slave; masked off y, last value kept in
  `Evt3Decoder.system_type`).
- ADDR_X 0x2: [10:0] x, [11] polarity -> one CD event at the current (time, y).
- VECT_BASE_X 0x3: [10:0] base x, [11] polarity for the following vectors.
- VECT_12 0x4 / VECT_8 0x5: validity mask [11:0] / [7:0]; bit j is an event at base + j; base += 12 / 8.
- TIME_LOW 0x6: t[11:0]. TIME_HIGH 0x8: t[23:12] (one tick = 4096 us; 4096 ticks = 2^24 us = 16.777216 s).
- EXT_TRIGGER 0xA: [0] edge value, [11:8] channel id -> one trigger at the current time.
- OTHERS 0xE, CONTINUED_4 0x7, CONTINUED_12 0xF: monitoring payloads, counted and skipped.
- Codes 0x1, 0x9 (padding on some cameras), 0xB-0xD: counted as unknown and skipped.

Time. ``t_us = (T << 12) | TIME_LOW`` where T is an int64 absolute tick count: the 12-bit TIME_HIGH values
unwrapped with a higher-order counter, so clean times are int64 us and never decrease. A TIME_HIGH that
advances the tick clears TIME_LOW (events before the next TIME_LOW sit at the start of the tick); a repeated
TIME_HIGH keeps it. Events whose (x, y) fall outside width x height are not emitted as clean events.

Time-high check (locked state). Let ``d = (v - T) mod 4096`` for a TIME_HIGH word with value v.
``0 <= d <= max_time_high_jumps`` is genuine progress, ``T += d``; the 2^24 roll-over is simply the step
0xFFF -> 0x000 (d = 1), so accepted roll-overs are always exactly 4096 accepted ticks apart. Any other value
-- a backward step (other than that wrap) or a forward jump larger than ``max_time_high_jumps`` ticks -- is a
corruption: the decoder unlocks and opens a corrupt span. This is what catches the paper's cold-camera
failure, where spurious TIME_HIGH values make a trusting decoder roll over many times within seconds instead
of once per 16.78 s. Unlike event_camera_codecs (which lets TIME_HIGH step back up to 10 ticks), even a small
backward step opens a span: time stays monotonic, and a sensor re-sending TIME_HIGH every ~10-20 us re-locks
within `relock_words` of them, so a genuine glitch costs well under a millisecond of quarantined events.

Lag-one confirmation. A TIME_HIGH that advances the tick is itself only trusted once the next TIME_HIGH agrees
with it (0 <= d <= max_time_high_jumps). Until then the events after it are tentative: if the next TIME_HIGH
is a corruption, they are moved to the quarantine of the new span as well (the advancing value may have been
the first spurious one). Tentative events at the end of a packet are held back and returned by the next
`feed` (or by `flush` at the end of the stream), so a returned clean event never needs to be retracted.

Re-lock rule (unlocked state). The decoder counts consecutive TIME_HIGH words whose successive steps are all
in [0, max_time_high_jumps]. When `relock_words` of them agree, it re-locks on the last value v, placed at
``T = T_ref + ((v - T_ref) mod 4096)`` after the last confirmed tick ``T_ref``: this is exact for corrupt
spans (or dropped data) shorter than 16.78 s and keeps time monotonic. If v lies less than
`relock_behind_ticks` (default 256 ticks, ~1 s) behind ``T_ref`` the decoder waits instead (re-locking there
would fake a roll-over). A span that really lasted longer than 16.78 s re-locks short by whole multiples of
2^24 us; clock sync against triggers or host stamps must catch that (it is the format's own ambiguity).

Before the first TIME_HIGH the time is unknown: such events are quarantined in a span with reason
``before_first_time_high`` (that is what the reference decoders do, they drop them). The first TIME_HIGH
locks immediately (tick = its value, counter 0), subject to lag-one confirmation like any advance; so a
stream that starts after 2^24 us of sensor uptime decodes modulo 2^24 us, as with every EVT3 decoder.

Quarantine (`Evt3Chunk.quarantine`). Events and triggers decoded while unlocked come with their span and the
*raw* 24-bit word time ``(TIME_HIGH << 12) | TIME_LOW`` (no roll-over counter; untrusted); each span gives
``t_lo_us`` (last clean time before it) and ``t_hi_us`` (last microsecond of the re-lock tick), between which
the true times lie if the span was shorter than 16.78 s. Two more per-event reasons exist without a span:
``REASON_TIME_BACKWARD`` (locked, but TIME_LOW puts the event before the last clean time; absolute t_us kept)
and ``REASON_OUT_OF_BOUNDS`` (x >= width or y >= height; absolute t_us kept). Nothing is dropped silently:
every CD event and trigger in the words is either clean or quarantined.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from stages.decode.params import DecodeParams

logger = logging.getLogger(__name__)

REASON_BEFORE_FIRST_TIME_HIGH = 1
REASON_TIME_HIGH_CORRUPT = 2
REASON_TIME_BACKWARD = 3
REASON_OUT_OF_BOUNDS = 4
SPAN_REASONS = {
    REASON_BEFORE_FIRST_TIME_HIGH: "before_first_time_high",
    REASON_TIME_HIGH_CORRUPT: "time_high_jump",
}

_DEFAULTS = DecodeParams()
_RAW24 = 0xFFFFFF
_LOWBIT_INDEX = np.zeros(2049, dtype=np.int64)  # bit index of a power of two <= 2^11
_LOWBIT_INDEX[1 << np.arange(12)] = np.arange(12)

# Decoder state (int64 vector kept between feeds). TH: tick in use (absolute); TH_RAW: last TIME_HIGH value;
# REF: last confirmed tick (re-lock reference); RUN: agreeing TIME_HIGH words while unlocked; TENT: events
# after the last advance are unconfirmed, from output index SEGC / SEGT (triggers), stream word SEGWORD, with
# TLAST_SEG the last clean time before them; TLAST: last clean time; SPAN: open span row or -1; WORD0: stream
# index of words[0]; N*: output counts and per-packet counters; NEED_*: capacity the kernel asks for; then the
# decoder's settings (sensor size, max jump, re-lock words, re-lock behind ticks).
# The block S_TENT .. S_WORD0 is contiguous so that a feed reads it in one operation.
(S_TH, S_TH_RAW, S_LOW, S_Y, S_BASE, S_POL, S_LOCKED, S_EVER, S_REF, S_RUN, S_TLAST, S_TLAST_SEG, S_SEGWORD,
 S_TENT, S_SPAN, S_NC, S_SEGC, S_NT, S_SEGT, S_NQ, S_NQT, S_NSP, S_NROLL, S_NOTHERS, S_NCONT, S_NUNK, S_WORD0,
 S_SYS, S_NEED_C, S_NEED_Q, S_NEED_T, S_NEED_QT, S_NEED_SP, S_WIDTH, S_HEIGHT, S_MAXJ, S_RELOCK, S_BEHIND,
 S_SIZE) = range(39)  # fmt: skip
# columns of the 2-D int64 outputs: clean triggers, quarantined events / triggers, span rows
TR_T, TR_EDGE, TR_ID, TR_SIZE = range(4)
Q_T, Q_X, Q_Y, Q_P, Q_REASON, Q_SPAN, Q_SIZE = range(7)
QT_T, QT_EDGE, QT_ID, QT_REASON, QT_SPAN, QT_SIZE = range(6)
SP_WSTART, SP_WSTOP, SP_REASON, SP_TLO, SP_THI, SP_NEV, SP_NTRIG, SP_SIZE = range(8)


class Evt3FormatError(ValueError):
    """A packet that is not a whole number of 16-bit EVT3 words; the caller counts it and skips it."""


@dataclass(frozen=True)
class CorruptSpan:
    """Words whose CD events / triggers were quarantined because the sensor time could not be trusted.

    word_start/word_stop: packet-relative word range (clipped to this packet; the span may begin in an
    earlier packet, see stream_word_start, and run on past the packet while `open`). stream_word_*: word
    indices counted from the decoder's first word (stop -1 while open). t_lo_us: last clean time before the
    span (-1 if none); t_hi_us: last us of the tick where decoding re-locked (-1 while open). n_events /
    n_triggers: quarantined in this chunk.
    """

    word_start: int
    word_stop: int
    stream_word_start: int
    stream_word_stop: int
    reason: str
    t_lo_us: int
    t_hi_us: int
    n_events: int
    n_triggers: int
    open: bool


@dataclass(frozen=True)
class Evt3Quarantine:
    """CD events (Q,) and triggers (R,) held apart from the clean stream, and the corrupt spans of a packet.

    t_us int64: raw 24-bit word time for span reasons (untrusted), absolute for REASON_TIME_BACKWARD and
    REASON_OUT_OF_BOUNDS. x, y uint16; p uint8; reason uint8 (REASON_*); span int32 (index into `spans`,
    -1 if none). Triggers likewise with the trig_ prefix (trig_edge, trig_id uint8).
    """

    t_us: np.ndarray
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray
    reason: np.ndarray
    span: np.ndarray
    trig_t_us: np.ndarray
    trig_edge: np.ndarray
    trig_id: np.ndarray
    trig_reason: np.ndarray
    trig_span: np.ndarray
    spans: tuple[CorruptSpan, ...]


class Evt3Chunk(NamedTuple):
    """Result of one `Evt3Decoder.feed` (or `flush`); a NamedTuple because one is built per bag packet
    (~1 ms of data) and a frozen dataclass costs 4 us to build, a third of the per-packet overhead.

    Clean CD events (N,): t_us int64 us (non-decreasing across the whole stream), x, y uint16, p uint8
    (1 = ON); views of the decoder's append-only output arena (never overwritten; chunks are disjoint, and an
    arena lives while any chunk's view of it does). Clean triggers (M,): trig_t_us int64, trig_edge uint8
    (value as encoded), trig_id uint8.
    `quarantine`: what was held apart (shared empty instance when nothing was). Counters are for the words
    of this packet: n_rollovers (accepted 2^24 us wraps), n_others (OTHERS), n_continued (CONTINUED_4/12),
    n_unknown (codes 0x1, 0x9, 0xB-0xD).
    """

    t_us: np.ndarray
    x: np.ndarray
    y: np.ndarray
    p: np.ndarray
    trig_t_us: np.ndarray
    trig_edge: np.ndarray
    trig_id: np.ndarray
    quarantine: Evt3Quarantine
    n_words: int
    n_rollovers: int
    n_others: int
    n_continued: int
    n_unknown: int


@njit(cache=True, inline="always")
def _status(locked, ever, th, th_raw, low, tlast, span):
    """(clean_ok, t_clean, q_reason, q_time, q_span) for the current time state."""
    if ever == 0:
        return False, 0, REASON_BEFORE_FIRST_TIME_HIGH, low, span
    if locked == 0:
        return False, 0, REASON_TIME_HIGH_CORRUPT, (th_raw << 12) | low, span
    t = (th << 12) | low
    if t >= tlast:
        return True, t, 0, t, -1
    return False, t, REASON_TIME_BACKWARD, t, -1


@njit(cache=True, inline="always")
def _put_q(q, nq, sp, ok, tc, qtime, qreason, qspan, x, y, p):
    """Write quarantined event nq: out of bounds (with its clean time) when `ok`, else for the time reason."""
    q[nq, Q_X] = x
    q[nq, Q_Y] = y
    q[nq, Q_P] = p
    if ok:
        q[nq, Q_T] = tc
        q[nq, Q_REASON] = REASON_OUT_OF_BOUNDS
        q[nq, Q_SPAN] = -1
    else:
        q[nq, Q_T] = qtime
        q[nq, Q_REASON] = qreason
        q[nq, Q_SPAN] = qspan
        if qspan >= 0:
            sp[qspan, SP_NEV] += 1


@njit(cache=True, nogil=True)  # nogil: the bag reader's thread runs meanwhile (pipeline/prefetch)
def _decode_kernel(words, i0, kc, seg0, kt, s, ct, cx, cy, cp, tr, q, qtr, sp):
    """One pass over words[i0:] into preallocated outputs; returns the index reached (< len: out of room).

    i0 == 0 starts a packet: its counters restart; events are written from ct.. index kc on, after the
    previous packet's tentative tail at [seg0, kc), triggers after the kt carried ones in tr; span row 0 is
    open when s[S_SPAN] >= 0.
    """
    n = words.shape[0]
    if i0 == 0:
        s[S_NC] = kc
        s[S_SEGC] = seg0
        s[S_NT] = kt
        s[S_SEGT] = s[S_NQ] = s[S_NQT] = 0
        s[S_NROLL] = s[S_NOTHERS] = s[S_NCONT] = s[S_NUNK] = 0
        s[S_NSP] = 1 if s[S_SPAN] >= 0 else 0
    width = s[S_WIDTH]
    height = s[S_HEIGHT]
    max_jump = s[S_MAXJ]
    relock_words = s[S_RELOCK]
    relock_behind = s[S_BEHIND]
    word0 = s[S_WORD0]
    th = s[S_TH]
    th_raw = s[S_TH_RAW]
    low = s[S_LOW]
    ey = s[S_Y]
    base = s[S_BASE]
    pol = s[S_POL]
    locked = s[S_LOCKED]
    ever = s[S_EVER]
    tent = s[S_TENT]
    ref = s[S_REF]
    run = s[S_RUN]
    tlast = s[S_TLAST]
    tlast_seg = s[S_TLAST_SEG]
    segc = s[S_SEGC]
    segt = s[S_SEGT]
    segword = s[S_SEGWORD]
    span = s[S_SPAN]
    nc = s[S_NC]
    nq = s[S_NQ]
    nt = s[S_NT]
    nqt = s[S_NQT]
    nsp = s[S_NSP]
    nroll = s[S_NROLL]
    nothers = s[S_NOTHERS]
    ncont = s[S_NCONT]
    nunk = s[S_NUNK]
    sys_type = s[S_SYS]
    cap_c = ct.shape[0]
    cap_t = tr.shape[0]
    cap_q = q.shape[0]
    cap_qt = qtr.shape[0]
    cap_sp = sp.shape[0]
    need_c = need_q = need_t = need_qt = need_sp = 0
    ok, tc, qreason, qtime, qspan = _status(locked, ever, th, th_raw, low, tlast, span)
    y_ok = ey < height
    stop = n  # the word reached: n, or the word that found an output full (not consumed)
    i = i0
    while i < n:
        # Fast loop: the words of a locked, clean stream, touching only the state they change (a loop over
        # few variables keeps them in registers: 20 % faster on the real IMX636 bag). Any other word -- an
        # event that is not clean or finds its output full, a corrupt TIME_HIGH, a trigger, an unknown code --
        # leaves it for the general handling below, which decides everything. Indices are cast to unsigned
        # here: numba then skips its negative-index wrap-around on every load and store (another 14 %).
        while locked and i < n:
            w = np.int64(words[np.uint64(i)])
            c = w >> 12
            if c == 2:  # ADDR_X
                xx = w & 0x7FF
                if not (ok and xx < width and y_ok and nc < cap_c):
                    break
                ct[np.uint64(nc)] = tc
                cx[np.uint64(nc)] = xx
                cy[np.uint64(nc)] = ey
                cp[np.uint64(nc)] = (w >> 11) & 1
                nc += 1
                tlast = tc
            elif c == 6:  # TIME_LOW
                low = w & 0xFFF
                tc = (th << 12) | low
                ok = tc >= tlast
                if not ok:
                    qreason, qtime, qspan = REASON_TIME_BACKWARD, tc, -1
            elif c == 0:  # ADDR_Y
                ey = w & 0x7FF
                sys_type = (w >> 11) & 1
                y_ok = ey < height
            elif c == 4 or c == 5:  # VECT_12 / VECT_8
                nbits = 12 if c == 4 else 8
                if not (ok and y_ok and base + nbits <= width and nc + 12 <= cap_c):
                    break
                m = w & (0xFFF if c == 4 else 0xFF)
                for j in range(nbits):  # branch-free: write every slot, advance on set bits
                    ct[np.uint64(nc)] = tc
                    cx[np.uint64(nc)] = base + j
                    cy[np.uint64(nc)] = ey
                    cp[np.uint64(nc)] = pol
                    nc += (m >> j) & 1
                tlast = tc
                base += nbits
            elif c == 3:  # VECT_BASE_X
                base = w & 0x7FF
                pol = (w >> 11) & 1
            elif c == 8:  # TIME_HIGH: a repeat or a genuine advance; a corruption goes to the general path
                v = w & 0xFFF
                d = (v - th) & 0xFFF
                if d == 0:
                    tent = 0
                elif d <= max_jump:
                    segc = nc
                    segt = nt
                    tlast_seg = tlast
                    segword = word0 + i
                    ref = th
                    if (th & 0xFFF) + d > 0xFFF:
                        nroll += 1
                    th += d
                    th_raw = v
                    tent = 1
                    low = 0
                    ok, tc, qreason, qtime, qspan = _status(locked, ever, th, th_raw, low, tlast, span)
                else:
                    break
            elif c == 14:  # OTHERS
                nothers += 1
            elif c == 7 or c == 15:  # CONTINUED_4 / CONTINUED_12
                ncont += 1
            else:
                break
            i += 1
        if i >= n:
            break
        w = np.int64(words[i])
        c = w >> 12
        if c == 2:  # ADDR_X
            if nc >= cap_c:
                need_c = nc + 1
                stop = i
                break
            xx = w & 0x7FF
            if ok and xx < width and y_ok:
                ct[nc] = tc
                cx[nc] = xx
                cy[nc] = ey
                cp[nc] = (w >> 11) & 1
                nc += 1
                tlast = tc
            else:
                if nq >= cap_q:
                    need_q = nq + 1
                    stop = i
                    break
                _put_q(q, nq, sp, ok, tc, qtime, qreason, qspan, xx, ey, (w >> 11) & 1)
                nq += 1
        elif c == 6:  # TIME_LOW
            low = w & 0xFFF  # reached unlocked only (the fast loop takes TIME_LOW while locked)
            ok, tc, qreason, qtime, qspan = _status(locked, ever, th, th_raw, low, tlast, span)
        elif c == 0:  # ADDR_Y
            ey = w & 0x7FF
            sys_type = (w >> 11) & 1
            y_ok = ey < height
        elif c == 4 or c == 5:  # VECT_12 / VECT_8
            nbits = 12 if c == 4 else 8
            if nc + 12 > cap_c:
                need_c = nc + 12
                stop = i
                break
            m = w & (0xFFF if c == 4 else 0xFF)
            if ok and y_ok and base + nbits <= width:
                while m:
                    j = _LOWBIT_INDEX[m & -m]
                    ct[nc] = tc
                    cx[nc] = base + j
                    cy[nc] = ey
                    cp[nc] = pol
                    nc += 1
                    m &= m - 1
                tlast = tc
            else:
                if nq + 12 > cap_q:
                    need_q = nq + 12
                    stop = i
                    break
                for j in range(nbits):
                    if (m >> j) & 1:
                        xx = base + j
                        if ok and xx < width and y_ok:
                            ct[nc] = tc
                            cx[nc] = xx
                            cy[nc] = ey
                            cp[nc] = pol
                            nc += 1
                            tlast = tc
                        else:
                            _put_q(q, nq, sp, ok, tc, qtime, qreason, qspan, xx, ey, pol)
                            nq += 1
            base += nbits
        elif c == 3:  # VECT_BASE_X
            base = w & 0x7FF
            pol = (w >> 11) & 1
        elif c == 8:  # TIME_HIGH
            v = w & 0xFFF
            if locked:
                # A corruption (the fast loop takes every repeat and genuine advance while locked): unlock, open
                # a span, take back the unconfirmed events.
                mv = nc - segc if tent else 0
                mvt = nt - segt if tent else 0
                if nq + mv > cap_q or nqt + mvt > cap_qt or nsp >= cap_sp:
                    need_q = nq + mv
                    need_qt = nqt + mvt
                    need_sp = nsp + 1
                    stop = i
                    break
                if tent:
                    wstart = segword
                    for k in range(segc, nc):
                        q[nq, Q_T] = ct[k] & _RAW24
                        q[nq, Q_X] = cx[k]
                        q[nq, Q_Y] = cy[k]
                        q[nq, Q_P] = cp[k]
                        q[nq, Q_REASON] = REASON_TIME_HIGH_CORRUPT
                        q[nq, Q_SPAN] = nsp
                        nq += 1
                    for k in range(segt, nt):
                        qtr[nqt, QT_T] = tr[k, TR_T] & _RAW24
                        qtr[nqt, QT_EDGE] = tr[k, TR_EDGE]
                        qtr[nqt, QT_ID] = tr[k, TR_ID]
                        qtr[nqt, QT_REASON] = REASON_TIME_HIGH_CORRUPT
                        qtr[nqt, QT_SPAN] = nsp
                        nqt += 1
                    nc = segc
                    nt = segt
                    tlast = tlast_seg
                else:
                    wstart = word0 + i
                    ref = th
                sp[nsp, SP_WSTART] = wstart
                sp[nsp, SP_WSTOP] = -1
                sp[nsp, SP_REASON] = REASON_TIME_HIGH_CORRUPT
                sp[nsp, SP_TLO] = tlast
                sp[nsp, SP_THI] = -1
                sp[nsp, SP_NEV] = mv
                sp[nsp, SP_NTRIG] = mvt
                span = nsp
                nsp += 1
                locked = 0
                tent = 0
                run = 1
                th_raw = v
                low = 0
                ok, tc, qreason, qtime, qspan = _status(locked, ever, th, th_raw, low, tlast, span)
            elif ever:  # unlocked: count agreeing words, re-lock after relock_words of them
                if ((v - th_raw) & 0xFFF) <= max_jump:
                    run += 1
                else:
                    run = 1
                if v != th_raw:
                    low = 0
                th_raw = v
                if run >= relock_words:
                    d = (v - ref) & 0xFFF
                    if d < 4096 - relock_behind:
                        if (ref & 0xFFF) + d > 0xFFF:
                            nroll += 1
                        th = ref + d
                        ref = th
                        locked = 1
                        tent = 0
                        sp[span, SP_WSTOP] = word0 + i
                        sp[span, SP_THI] = ((th + 1) << 12) - 1
                        span = -1
                ok, tc, qreason, qtime, qspan = _status(locked, ever, th, th_raw, low, tlast, span)
            else:  # first TIME_HIGH of the stream: lock on it, tentatively
                ever = 1
                locked = 1
                tent = 1
                th = v
                th_raw = v
                ref = v
                low = 0
                segc = nc
                segt = nt
                tlast_seg = tlast
                segword = word0 + i
                if span >= 0:
                    sp[span, SP_WSTOP] = word0 + i
                    sp[span, SP_THI] = ((v + 1) << 12) - 1
                    if span == nsp - 1 and sp[span, SP_WSTART] == word0 + i:
                        nsp -= 1  # empty: the stream starts with TIME_HIGH
                    span = -1
                ok, tc, qreason, qtime, qspan = _status(locked, ever, th, th_raw, low, tlast, span)
        elif c == 10:  # EXT_TRIGGER
            if ok:
                if nt >= cap_t:
                    need_t = nt + 1
                    stop = i
                    break
                tr[nt, TR_T] = tc
                tr[nt, TR_EDGE] = w & 1
                tr[nt, TR_ID] = (w >> 8) & 0xF
                nt += 1
                tlast = tc
            else:
                if nqt >= cap_qt:
                    need_qt = nqt + 1
                    stop = i
                    break
                qtr[nqt, QT_T] = qtime
                qtr[nqt, QT_EDGE] = w & 1
                qtr[nqt, QT_ID] = (w >> 8) & 0xF
                qtr[nqt, QT_REASON] = qreason
                qtr[nqt, QT_SPAN] = qspan
                if qspan >= 0:
                    sp[qspan, SP_NTRIG] += 1
                nqt += 1
        elif c == 14:  # OTHERS
            nothers += 1
        elif c == 7 or c == 15:  # CONTINUED_4 / CONTINUED_12
            ncont += 1
        else:
            nunk += 1
        i += 1
    s[S_TH] = th
    s[S_TH_RAW] = th_raw
    s[S_LOW] = low
    s[S_Y] = ey
    s[S_BASE] = base
    s[S_POL] = pol
    s[S_LOCKED] = locked
    s[S_EVER] = ever
    s[S_TENT] = tent
    s[S_REF] = ref
    s[S_RUN] = run
    s[S_TLAST] = tlast
    s[S_TLAST_SEG] = tlast_seg
    s[S_SEGC] = segc
    s[S_SEGT] = segt
    s[S_SEGWORD] = segword
    s[S_SPAN] = span
    s[S_NC] = nc
    s[S_NQ] = nq
    s[S_NT] = nt
    s[S_NQT] = nqt
    s[S_NSP] = nsp
    s[S_NROLL] = nroll
    s[S_NOTHERS] = nothers
    s[S_NCONT] = ncont
    s[S_NUNK] = nunk
    s[S_SYS] = sys_type
    s[S_NEED_C] = need_c
    s[S_NEED_Q] = need_q
    s[S_NEED_T] = need_t
    s[S_NEED_QT] = need_qt
    s[S_NEED_SP] = need_sp
    if stop == n:
        s[S_WORD0] = word0 + n
    return stop


_WORD = np.dtype("<u2")  # EVT3 words are little-endian; the kernel reads them natively
if not _WORD.isnative:
    raise ImportError("stages.decode.codecs.evt3 needs a little-endian host (EVT3 words are little-endian)")
_EMPTY = {np.dtype(d): np.empty(0, dtype=d) for d in (np.int64, np.int32, np.uint16, np.uint8)}
_EMPTY_ROWS = {k: np.empty((0, k), dtype=np.int64) for k in (TR_SIZE, Q_SIZE, QT_SIZE, SP_SIZE)}


def _rows(rows: np.ndarray, used: int, need: int, minimum: int) -> np.ndarray:
    """Copy of the 2-D array `rows` with room for at least `need` rows (doubling, at least `minimum`)."""
    out = np.empty((max(2 * rows.shape[0], need, minimum), rows.shape[1]), dtype=np.int64)
    out[:used] = rows[:used]
    return out


def _column(rows: np.ndarray, col: int, dtype) -> np.ndarray:
    if rows.shape[0] == 0:
        return _EMPTY[np.dtype(dtype)]
    return rows[:, col].astype(dtype)


def _trigger_columns(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_us int64, edge uint8, id uint8) of clean trigger rows."""
    if rows.shape[0] == 0:
        return _NO_TRIGGERS
    return rows[:, TR_T].copy(), rows[:, TR_EDGE].astype(np.uint8), rows[:, TR_ID].astype(np.uint8)


_I64, _I32, _U16, _U8 = (_EMPTY[np.dtype(d)] for d in (np.int64, np.int32, np.uint16, np.uint8))
_NO_TRIGGER_ROWS = _EMPTY_ROWS[TR_SIZE]
_NO_QUARANTINE_ROWS = (_EMPTY_ROWS[Q_SIZE], _EMPTY_ROWS[QT_SIZE], _EMPTY_ROWS[SP_SIZE])
ARENA_EVENTS = 1 << 18  # events per output arena (3.75 MiB); see Evt3Decoder.feed
_NO_TRIGGERS = (_I64, _U8, _U8)
_NO_QUARANTINE = Evt3Quarantine(_I64, _U16, _U16, _U8, _U8, _I32, _I64, _U8, _U8, _U8, _I32, ())


def _as_words(words: np.ndarray | bytes | bytearray | memoryview) -> np.ndarray:
    if isinstance(words, bytes) and not len(words) % 2:
        return np.frombuffer(words, dtype=_WORD)
    if isinstance(words, np.ndarray):
        if words.dtype == np.uint8 and words.ndim == 1 and words.flags.c_contiguous and not words.size % 2:
            return words.view(_WORD)  # what the decode stage passes: a bag message's byte array
        if words.ndim != 1:
            raise Evt3FormatError(
                f"EVT3 packet array has shape {words.shape}; pass a 1-D uint8 or uint16 array"
            )
        if words.dtype == np.uint16:
            return np.ascontiguousarray(words)
        if words.dtype != np.uint8:
            raise Evt3FormatError(
                f"EVT3 packet array has dtype {words.dtype}; pass uint8 bytes or uint16 words"
            )
        words = np.ascontiguousarray(words).data
    buf = memoryview(words).cast("B")
    if buf.nbytes % 2:
        raise Evt3FormatError(
            f"EVT3 packet has {buf.nbytes} bytes, not a whole number of 16-bit words; count the packet as "
            "malformed and skip it"
        )
    return np.frombuffer(buf, dtype=_WORD)


class Evt3Decoder:
    """Stateful EVT3 decoder for one camera; feed its EventPacket payloads in bag order.

    width/height: sensor size in px (events outside are quarantined as out of bounds).
    max_time_high_jumps: largest forward TIME_HIGH step, in 4096-us ticks, accepted between consecutive
    TIME_HIGH words as genuine (a sensor re-sends TIME_HIGH many times per tick, so real steps are 0 or 1;
    the default 4 tolerates a few lost words). relock_words: consecutive agreeing TIME_HIGH words needed to
    re-lock after a corruption. relock_behind_ticks: re-locking waits while the agreed value lies fewer ticks
    than this behind the last confirmed one. Defaults: `DecodeParams`. See the module docstring for the
    detection, confirmation and re-lock rules.
    """

    def __init__(self, width: int, height: int, max_time_high_jumps: int = _DEFAULTS.evt3_max_time_high_jumps,
                 relock_words: int = _DEFAULTS.evt3_relock_words,
                 relock_behind_ticks: int = _DEFAULTS.evt3_relock_behind_ticks) -> None:
        if not (0 < width <= 2048 and 0 < height <= 2048):
            raise ValueError(
                f"Evt3Decoder: sensor size {width}x{height} px; EVT3 addresses are 11-bit (<= 2048)"
            )
        if not 1 <= max_time_high_jumps < 2048:
            raise ValueError(f"Evt3Decoder: max_time_high_jumps={max_time_high_jumps}; use 1..2047 ticks")
        if relock_words < 2:
            raise ValueError(
                f"Evt3Decoder: relock_words={relock_words}; at least 2 agreeing words are needed"
            )
        if not 0 <= relock_behind_ticks < 4096:
            raise ValueError(f"Evt3Decoder: relock_behind_ticks={relock_behind_ticks}; use 0..4095 ticks")
        self.width = int(width)
        self.height = int(height)
        self.max_time_high_jumps = int(max_time_high_jumps)
        self.relock_words = int(relock_words)
        self.relock_behind_ticks = int(relock_behind_ticks)
        s = np.zeros(S_SIZE, dtype=np.int64)
        s[S_TLAST] = s[S_TLAST_SEG] = np.iinfo(np.int64).min
        s[S_SPAN] = s[S_SYS] = -1
        s[S_WIDTH], s[S_HEIGHT], s[S_MAXJ], s[S_RELOCK] = width, height, max_time_high_jumps, relock_words
        s[S_BEHIND] = relock_behind_ticks
        self._s = s
        # the stream starts inside a "before first TIME_HIGH" span (dropped if the first word is TIME_HIGH)
        self._open_span: np.ndarray | None = np.array(
            [0, -1, REASON_BEFORE_FIRST_TIME_HIGH, -1, -1, 0, 0], dtype=np.int64
        )
        # Clean events are written into an append-only arena and returned as views of it, so a packet costs no
        # allocation (a third of the per-packet time at 1 ms packets). A full arena is replaced by a new one,
        # never overwritten: the views handed out keep the old one alive until their owners drop them.
        # [head, pos) holds the tentative tail carried to the next packet.
        self._arena = [np.empty(0, dtype=d) for d in (np.int64, np.uint16, np.uint16, np.uint8)]
        self._head = self._pos = 0
        self._carry_tr = _EMPTY_ROWS[TR_SIZE]
        self._words_seen = 0

    @property
    def system_type(self) -> int:
        """System-type bit of the last ADDR_Y word (0 master, 1 slave); -1 before any ADDR_Y."""
        return int(self._s[S_SYS])

    @property
    def words_seen(self) -> int:
        """Words fed so far (stream word index of the next packet's first word)."""
        return self._words_seen

    def feed(self, words: np.ndarray | bytes | bytearray | memoryview) -> Evt3Chunk:
        """Decode one packet (uint8 bytes or uint16 words, little-endian) and return its chunk.

        Raises Evt3FormatError (state untouched) for an odd byte count. Events after the packet's last
        unconfirmed TIME_HIGH advance are returned by the next feed/flush (lag-one confirmation).
        """
        w = _as_words(words)
        n = w.shape[0]
        s = self._s
        start, pos = self._head, self._pos
        ev = self._arena
        if pos + n + 16 > ev[0].shape[0]:  # room for one event per word; VECT words may ask for more below
            ev = self._new_arena(start, pos, pos - start + n + 16)
            start, pos = 0, pos - start
        kt = self._carry_tr.shape[0]
        tr = _rows(self._carry_tr, kt, kt, 16) if kt else _NO_TRIGGER_ROWS
        q, qtr, sp = _NO_QUARANTINE_ROWS
        if self._open_span is not None:
            sp = np.zeros((8, SP_SIZE), dtype=np.int64)
            sp[0] = self._open_span
            sp[0, SP_NEV] = sp[0, SP_NTRIG] = 0
            s[S_SPAN] = 0
        i = _decode_kernel(w, 0, pos, start, kt, s, *ev, tr, q, qtr, sp)  # type: ignore[call-arg]
        while i < n:  # out of room: grow what the kernel asked for and go on from word i
            if s[S_NEED_C] > ev[0].shape[0]:  # this packet's events so far move to a larger arena
                stop = int(s[S_NC])
                ev = self._new_arena(start, stop, 2 * (int(s[S_NEED_C]) - start + n - i))
                s[S_NC] -= start
                s[S_SEGC] -= start
                start = 0
            if s[S_NEED_T] > tr.shape[0]:
                tr = _rows(tr, int(s[S_NT]), int(s[S_NEED_T]), 16)
            if s[S_NEED_Q] > q.shape[0]:
                q = _rows(q, int(s[S_NQ]), int(s[S_NEED_Q]), 256)
            if s[S_NEED_QT] > qtr.shape[0]:
                qtr = _rows(qtr, int(s[S_NQT]), int(s[S_NEED_QT]), 16)
            if s[S_NEED_SP] > sp.shape[0]:
                sp = _rows(sp, int(s[S_NSP]), int(s[S_NEED_SP]), 8)
            i = _decode_kernel(w, i, pos, start, kt, s, *ev, tr, q, qtr, sp)  # type: ignore[call-arg]
        tent, span, nc, segc, nt, segt, nq, nqt, nsp, nroll, nothers, ncont, nunk = s[S_TENT:S_WORD0].tolist()
        if not tent:
            segc, segt = nc, nt
        ct, cx, cy, cp = ev
        self._head, self._pos = segc, nc  # the held-back tentative tail stays in the arena
        self._carry_tr = tr[segt:nt] if nt > segt else _EMPTY_ROWS[TR_SIZE]
        if span >= 0 or nsp:
            rows = sp[:nsp]
            self._open_span = rows[span].copy() if span >= 0 else None
            s[S_SPAN] = -1
        else:
            rows = _EMPTY_ROWS[SP_SIZE]
            self._open_span = None
        quarantine = self._quarantine(q[:nq], qtr[:nqt], rows, n) if nq or nqt or nsp else _NO_QUARANTINE
        self._words_seen += n
        trig_t, trig_edge, trig_id = _trigger_columns(tr[:segt]) if segt else _NO_TRIGGERS
        return Evt3Chunk(ct[start:segc], cx[start:segc], cy[start:segc], cp[start:segc], trig_t, trig_edge, trig_id,
                         quarantine, n, nroll, nothers, ncont, nunk)

    def _new_arena(self, start: int, stop: int, need: int) -> list[np.ndarray]:
        """A fresh arena for at least `need` events, holding the current one's [start, stop) at its start."""
        cap = max(ARENA_EVENTS, need)
        new = [np.empty(cap, dtype=a.dtype) for a in self._arena]
        for a, b in zip(new, self._arena, strict=True):
            a[:stop - start] = b[start:stop]
        self._arena = new
        return new

    def flush(self) -> Evt3Chunk:
        """End of stream: return the held-back tentative events and triggers as clean (none refuted)."""
        head, pos = self._head, self._pos
        ct, cx, cy, cp = self._arena
        self._head = pos
        trig_t, trig_edge, trig_id = _trigger_columns(self._carry_tr)
        self._carry_tr = _EMPTY_ROWS[TR_SIZE]
        self._s[S_TENT] = 0
        self._s[S_TLAST_SEG] = self._s[S_TLAST]
        return Evt3Chunk(ct[head:pos], cx[head:pos], cy[head:pos], cp[head:pos], trig_t, trig_edge, trig_id,
                         _NO_QUARANTINE, 0, 0, 0, 0, 0)

    def _quarantine(self, q: np.ndarray, qtr: np.ndarray, rows: np.ndarray, n: int) -> Evt3Quarantine:
        if q.shape[0] == 0 and qtr.shape[0] == 0 and rows.shape[0] == 0:
            return _NO_QUARANTINE
        spans = tuple(self._span(r, n) for r in rows)
        logger.debug("EVT3 packet at word %d: %d corrupt span(s), %d events and %d triggers quarantined",
                     self._words_seen, len(spans), q.shape[0], qtr.shape[0])  # fmt: skip
        return Evt3Quarantine(
            _column(q, Q_T, np.int64), _column(q, Q_X, np.uint16), _column(q, Q_Y, np.uint16),
            _column(q, Q_P, np.uint8), _column(q, Q_REASON, np.uint8), _column(q, Q_SPAN, np.int32),
            _column(qtr, QT_T, np.int64), _column(qtr, QT_EDGE, np.uint8), _column(qtr, QT_ID, np.uint8),
            _column(qtr, QT_REASON, np.uint8), _column(qtr, QT_SPAN, np.int32), spans,
        )  # fmt: skip

    def _span(self, row: np.ndarray, n: int) -> CorruptSpan:
        word0 = self._words_seen
        is_open = bool(row[SP_WSTOP] < 0)
        stop = n if is_open else int(row[SP_WSTOP]) - word0
        tlo = int(row[SP_TLO])
        return CorruptSpan(
            word_start=max(0, int(row[SP_WSTART]) - word0), word_stop=stop,
            stream_word_start=int(row[SP_WSTART]), stream_word_stop=int(row[SP_WSTOP]),
            reason=SPAN_REASONS[int(row[SP_REASON])], t_lo_us=tlo if tlo >= 0 else -1,
            t_hi_us=int(row[SP_THI]), n_events=int(row[SP_NEV]), n_triggers=int(row[SP_NTRIG]), open=is_open,
        )  # fmt: skip
