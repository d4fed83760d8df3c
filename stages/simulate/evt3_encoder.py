"""Prophesee EVT 3.0 encoder: CD events and external triggers -> 16-bit little-endian words.

Word layout (bits [15:12] = type code), as the sensor writes it and `stages.decode.evt3_decoder` reads it:

====  ============  ==================================================
code  word          payload
====  ============  ==================================================
0x0   ADDR_Y        [11] system type (0 = master), [10:0] y
0x2   ADDR_X        [11] polarity, [10:0] x -> one CD event
0x3   VECT_BASE_X   [11] polarity, [10:0] base x for the next vectors
0x4   VECT_12       [11:0] validity mask of x = base..base+11; base += 12
0x5   VECT_8        [7:0] validity mask of x = base..base+7; base += 8
0x6   TIME_LOW      [11:0] = t_us[11:0]
0x8   TIME_HIGH     [11:0] = t_us[23:12] (one tick = 4096 us, period 2^24 us)
0xA   EXT_TRIGGER   [11:8] channel id, [0] edge value
====  ============  ==================================================

Like a sensor, the encoder re-sends TIME_HIGH on a fixed grid of `time_high_period_us` (default 16 us; the
real IMX636 fixture shows one about every 11 us, often several in a row when quiet), from the first to the
last input time and through quiet periods. The grid contains every tick start, so consecutive TIME_HIGH
values differ by 0 or 1 (mod 4096) and the 2^24 us roll-over appears as 0xFFF -> 0x000. A TIME_LOW follows
before the next event (so decoders that do or do not reset TIME_LOW on TIME_HIGH agree).
"""

from __future__ import annotations

import itertools
import logging

import numpy as np

logger = logging.getLogger(__name__)

CODE_ADDR_Y = 0x0
CODE_ADDR_X = 0x2
CODE_VECT_BASE_X = 0x3
CODE_VECT_12 = 0x4
CODE_VECT_8 = 0x5
CODE_TIME_LOW = 0x6
CODE_TIME_HIGH = 0x8
CODE_EXT_TRIGGER = 0xA

_MAX_ADDR = 0x7FF  # 11-bit x / y
_VEC_REACH = 11  # the largest x step that stays inside a chain of VECT_12 words
_MIN_CORRUPT_OFFSET_TICKS = 64  # spurious TIME_HIGH values are at least this far (mod 4096) from the truth


def _check_1d(name: str, arr: np.ndarray, n: int) -> None:
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ValueError(
            f"encode_evt3: {name} has shape {arr.shape}, expected ({n},); pass 1-D arrays of equal length"
        )


def _check_range(name: str, arr: np.ndarray, lo: int, hi: int) -> None:
    if arr.size and (int(arr.min()) < lo or int(arr.max()) > hi):
        raise ValueError(
            f"encode_evt3: {name} spans [{int(arr.min())}, {int(arr.max())}], allowed [{lo}, {hi}]; fix it"
        )


def _check_sorted(name: str, t: np.ndarray) -> None:
    if t.size > 1:
        bad = np.flatnonzero(np.diff(t) < 0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"encode_evt3: {name} decreases at index {i + 1} ({int(t[i])} -> {int(t[i + 1])} us); "
                "sort the input by time"
            )


def _exclusive_cumsum(counts: np.ndarray) -> np.ndarray:
    out = np.zeros(counts.shape[0], dtype=np.int64)
    np.cumsum(counts[:-1], out=out[1:])
    return out


def encode_evt3(
    t_us: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    p: np.ndarray,
    trig_t_us: np.ndarray,
    trig_edge: np.ndarray,
    trig_id: np.ndarray,
    time_high_period_us: int = 16,
    t_from_us: int | None = None,
) -> np.ndarray:
    """Encode CD events (N,) and triggers (M,) into EVT3 words, uint16 (K,), in time order.

    t_us / trig_t_us: int64 sensor time in us, non-decreasing, >= 0 (any length of recording; the 24-bit
    roll-over is written as the sensor does). x, y: pixel address <= 2047. p: 1 = ON, 0 = OFF.
    trig_edge: 0/1 value as encoded; trig_id: channel 0..15. time_high_period_us: TIME_HIGH re-send period,
    a power of two <= 4096. t_from_us: when this call continues a stream whose previous words ended at sensor
    time `t_from_us`, the TIME_HIGH grid is written from there (as a streaming sensor does in a quiet period),
    so a decoder never sees TIME_HIGH jump across calls.

    The input order is preserved exactly on decoding: consecutive events with equal (t, y, p) and strictly
    increasing x, each step <= 11 px, are written as VECT_BASE_X + VECT_12 words (the last one VECT_8 when it
    fits); a lone event is one ADDR_X. ADDR_Y is written only when y changes. A trigger at the same t as CD
    events is written after them.
    """
    t_us = np.asarray(t_us, dtype=np.int64)
    n = t_us.shape[0]
    x = np.asarray(x)
    y = np.asarray(y)
    p = np.asarray(p)
    for name, arr in (("x", x), ("y", y), ("p", p)):
        _check_1d(name, arr, n)
    trig_t_us = np.asarray(trig_t_us, dtype=np.int64)
    m = trig_t_us.shape[0]
    trig_edge = np.asarray(trig_edge)
    trig_id = np.asarray(trig_id)
    for name, arr in (("trig_edge", trig_edge), ("trig_id", trig_id)):
        _check_1d(name, arr, m)
    for name, arr in (("x", x), ("y", y), ("p", p), ("trig_edge", trig_edge), ("trig_id", trig_id)):
        if arr.size and arr.dtype.kind not in "iub":
            raise ValueError(f"encode_evt3: {name} has dtype {arr.dtype}; pass integer arrays")
    if not (0 < time_high_period_us <= 4096 and time_high_period_us & (time_high_period_us - 1) == 0):
        raise ValueError(
            f"encode_evt3: time_high_period_us={time_high_period_us}; use a power of two <= 4096"
        )
    _check_range("t_us", t_us, 0, np.iinfo(np.int64).max >> 13)
    _check_range("trig_t_us", trig_t_us, 0, np.iinfo(np.int64).max >> 13)
    _check_range("x", x, 0, _MAX_ADDR)
    _check_range("y", y, 0, _MAX_ADDR)
    _check_range("p", p, 0, 1)
    _check_range("trig_edge", trig_edge, 0, 1)
    _check_range("trig_id", trig_id, 0, 15)
    _check_sorted("t_us", t_us)
    _check_sorted("trig_t_us", trig_t_us)
    if n + m == 0:
        return np.zeros(0, dtype=np.uint16)
    x32 = x.astype(np.int32)
    trig_edge, trig_id = trig_edge.astype(np.int64), trig_id.astype(np.int64)

    # --- CD segments: runs of equal (t, y, p) with strictly increasing x, steps <= 11 px
    new_seg = np.ones(n, dtype=bool)
    if n > 1:
        brk = new_seg[1:]
        np.not_equal(t_us[1:], t_us[:-1], out=brk)
        brk |= y[1:] != y[:-1]
        brk |= p[1:] != p[:-1]
        dx = np.diff(x32)
        brk |= (dx <= 0) | (dx > _VEC_REACH)
        del dx
    seg_first = np.flatnonzero(new_seg)
    del new_seg
    n_seg = seg_first.shape[0]
    seg_len = np.diff(np.append(seg_first, n))
    seg_base = x32[seg_first]
    seg_span = x32[seg_first + seg_len - 1] - seg_base
    lone = seg_len == 1
    seg_nvec = np.where(lone, 0, seg_span // 12 + 1)  # vector words after VECT_BASE_X
    seg_t = t_us[seg_first]
    seg_y = y[seg_first].astype(np.int64)
    y_change = np.ones(n_seg, dtype=np.int64)
    y_change[1:] = seg_y[1:] != seg_y[:-1]

    # --- units in stream order: CD segments and triggers merged by time (CD first at equal t)
    n_unit = n_seg + m
    cd_unit = np.arange(n_seg) + np.searchsorted(trig_t_us, seg_t, side="left")
    tr_unit = np.arange(m) + np.searchsorted(seg_t, trig_t_us, side="right")
    unit_t = np.empty(n_unit, dtype=np.int64)
    unit_t[cd_unit] = seg_t
    unit_t[tr_unit] = trig_t_us
    del seg_t
    slot = unit_t // time_high_period_us
    n_th = np.ones(n_unit, dtype=np.int64)  # TIME_HIGH words: every grid slot since the previous unit's
    n_th[1:] = np.diff(slot)
    if t_from_us is not None:
        if t_from_us > unit_t[0]:
            raise ValueError(f"encode_evt3: t_from_us={t_from_us} is after the first input time {unit_t[0]}")
        n_th[0] = slot[0] - t_from_us // time_high_period_us
    n_tl = np.ones(n_unit, dtype=np.int64)
    n_tl[1:] = (n_th[1:] > 0) | (unit_t[1:] != unit_t[:-1])
    count = n_th + n_tl
    count[cd_unit] += y_change + np.where(lone, 1, 1 + seg_nvec)
    count[tr_unit] += 1
    unit_off = _exclusive_cumsum(count)
    n_words = int(unit_off[-1] + count[-1])
    del count
    words = np.zeros(n_words, dtype=np.uint16)

    th_unit = np.repeat(np.arange(n_unit), n_th)
    th_rank = np.arange(th_unit.shape[0]) - np.repeat(_exclusive_cumsum(n_th), n_th)
    th_val = (((slot[th_unit] - n_th[th_unit] + 1 + th_rank) * time_high_period_us) >> 12) & 0xFFF
    words[unit_off[th_unit] + th_rank] = (CODE_TIME_HIGH << 12) | th_val
    del th_unit, th_rank, th_val, slot
    pos = unit_off + n_th  # TIME_LOW slot
    tl = np.flatnonzero(n_tl)
    words[pos[tl]] = (CODE_TIME_LOW << 12) | (unit_t[tl] & 0xFFF)
    pos += n_tl  # ADDR_Y slot of a CD unit, EXT_TRIGGER slot of a trigger
    del tl, unit_t, n_tl, n_th, unit_off
    words[pos[tr_unit]] = (CODE_EXT_TRIGGER << 12) | (trig_id << 8) | trig_edge
    seg_pos = pos[cd_unit]
    del pos, cd_unit, tr_unit
    ych = np.flatnonzero(y_change)
    words[seg_pos[ych]] = (CODE_ADDR_Y << 12) | seg_y[ych]
    seg_pos += y_change  # ADDR_X or VECT_BASE_X slot
    del ych, seg_y, y_change

    # --- CD words: lone events -> ADDR_X, runs -> VECT_BASE_X + VECT_12... (+ VECT_8)
    vec = np.flatnonzero(~lone)
    vec_pol = p[seg_first[vec]].astype(np.int64) << 11
    words[seg_pos[vec]] = (CODE_VECT_BASE_X << 12) | vec_pol | seg_base[vec]
    if n:
        # each event lands in one word: its ADDR_X, or bit `rel % 12` of vector word `rel // 12` of its run;
        # word positions never decrease along the events, so OR-reducing per position builds the masks
        seg_id = np.repeat(np.arange(n_seg, dtype=np.int32), seg_len)
        rel = x32 - seg_base[seg_id]
        quot = rel // 12
        rel -= 12 * quot
        lone_ev = np.flatnonzero(lone[seg_id])
        quot += 1
        quot[lone_ev] = 0
        ev_pos = seg_pos[seg_id]
        del seg_id
        ev_pos += quot
        del quot
        payload = np.left_shift(np.int32(1), rel)
        del rel
        payload[lone_ev] = (CODE_ADDR_X << 12) | (p[lone_ev].astype(np.int32) << 11) | x32[lone_ev]
        starts = np.concatenate([[0], np.flatnonzero(ev_pos[1:] != ev_pos[:-1]) + 1])
        words[ev_pos[starts]] = np.bitwise_or.reduceat(payload, starts)
        del ev_pos, payload, starts, lone_ev
    nvec = seg_nvec[vec]
    vw_first = _exclusive_cumsum(nvec)
    vw_seg = np.repeat(vec, nvec)
    vw_rank = np.arange(vw_seg.shape[0]) - np.repeat(vw_first, nvec)
    vw_code = np.full(vw_seg.shape[0], CODE_VECT_12 << 12, dtype=np.uint16)
    last_fill = seg_span[vec] - 12 * (nvec - 1)  # offset of the last event inside the last vector word
    vw_code[(vw_first + nvec - 1)[last_fill < 8]] = CODE_VECT_8 << 12
    words[seg_pos[vw_seg] + 1 + vw_rank] |= vw_code
    logger.debug("encoded %d CD events and %d triggers into %d EVT3 words", n, m, n_words)
    return words


def word_times_us(words: np.ndarray) -> np.ndarray:
    """Sensor time in us (int64, (K,)) in force at each word of a clean EVT3 stream.

    Same time rules as the decoder: TIME_HIGH sets t[23:12] (a value lower than the previous one counts one
    2^24 us roll-over) and clears t[11:0] when it advances, TIME_LOW sets t[11:0]. Words before the first
    TIME_HIGH get that TIME_HIGH's time. Meant for `split_packets` on clean streams (not corrupted ones).
    """
    w = np.asarray(words, dtype=np.uint16).astype(np.int64)
    code = w >> 12
    idx = np.arange(w.shape[0])
    th_at = np.flatnonzero(code == CODE_TIME_HIGH)
    if th_at.size == 0:
        raise ValueError("word_times_us: no TIME_HIGH word in the stream; cannot place words in time")
    th_val = w[th_at] & 0xFFF
    epoch = np.zeros(th_at.shape[0], dtype=np.int64)
    np.cumsum(th_val[1:] < th_val[:-1], out=epoch[1:])
    th_abs_us = ((epoch << 12) + th_val) << 12
    advance = np.ones(th_at.shape[0], dtype=bool)
    advance[1:] = th_val[1:] != th_val[:-1]
    last_th = np.maximum.accumulate(np.where(code == CODE_TIME_HIGH, idx, -1))
    last_adv = np.full(w.shape[0], -1, dtype=np.int64)
    last_adv[th_at[advance]] = th_at[advance]
    last_adv = np.maximum.accumulate(last_adv)
    last_tl = np.maximum.accumulate(np.where(code == CODE_TIME_LOW, idx, -1))
    th_rank = np.searchsorted(th_at, np.maximum(last_th, th_at[0]))
    low = np.where((last_tl > last_adv) & (last_th >= 0), w[np.maximum(last_tl, 0)] & 0xFFF, 0)
    return th_abs_us[th_rank] + low


def split_packets(
    words: np.ndarray, t_us_per_word: np.ndarray, time_slice_us: int, max_packet_bytes: int | None = None
) -> list[np.ndarray]:
    """Cut a word stream into ROS EventPacket payloads like the event_camera driver does.

    A new packet starts at the first word whose time enters the next `time_slice_us` slot (slots counted from
    the first word's time), and, if `max_packet_bytes` is given, whenever a packet would exceed that many
    bytes. Cuts fall between words only; decoder state (time, y, vector base) continues across packets.
    Returns views into `words`, uint16 (K_i,), in order; empty slots produce no packet.
    """
    words = np.asarray(words, dtype=np.uint16)
    t = np.asarray(t_us_per_word, dtype=np.int64)
    if t.shape != words.shape:
        raise ValueError(
            f"split_packets: t_us_per_word has shape {t.shape}, words {words.shape}; pass one time per word"
        )
    if time_slice_us <= 0:
        raise ValueError(f"split_packets: time_slice_us={time_slice_us}; pass a positive slice length in us")
    if max_packet_bytes is not None and max_packet_bytes < 2:
        raise ValueError(
            f"split_packets: max_packet_bytes={max_packet_bytes}; a packet holds at least one 2-byte word"
        )
    if words.size == 0:
        return []
    if np.any(np.diff(t) < 0):
        raise ValueError(
            "split_packets: t_us_per_word decreases; compute it on the clean stream (word_times_us)"
        )
    slot = (t - t[0]) // time_slice_us
    starts = np.flatnonzero(np.diff(slot) != 0) + 1
    bounds = np.concatenate([[0], starts, [words.size]])
    if max_packet_bytes is not None:
        max_words = max_packet_bytes // 2
        pieces = [np.arange(a, b, max_words) for a, b in itertools.pairwise(bounds)]
        bounds = np.concatenate([*pieces, np.array([words.size])])
    return np.split(words, bounds[1:-1])


def corrupt_time_high(
    words: np.ndarray, rng: np.random.Generator, start_word: int, n_words: int
) -> np.ndarray:
    """Copy of `words` where every TIME_HIGH in words[start_word : start_word + n_words] is made spurious.

    Reproduces the cold-camera failure seen in the paper: each spurious value is the true one plus a random
    offset in [64, 4032] ticks (mod 4096), so a decoder that trusts TIME_HIGH sees it jump back and "roll
    over" about every second TIME_HIGH, i.e. many times per second instead of once per 16.78 s.
    """
    out = np.array(words, dtype=np.uint16, copy=True)
    if start_word < 0 or n_words <= 0 or start_word + n_words > out.size:
        raise ValueError(
            f"corrupt_time_high: span [{start_word}, {start_word + n_words}) is outside the "
            f"{out.size} words; fix it"
        )
    span = out[start_word : start_word + n_words]
    th = np.flatnonzero((span >> 12) == CODE_TIME_HIGH)
    if th.size == 0:
        raise ValueError(
            f"corrupt_time_high: no TIME_HIGH word in [{start_word}, {start_word + n_words}); widen it"
        )
    offset = rng.integers(_MIN_CORRUPT_OFFSET_TICKS, 4096 - _MIN_CORRUPT_OFFSET_TICKS + 1, size=th.size)
    span[th] = (CODE_TIME_HIGH << 12) | ((span[th].astype(np.int64) + offset) & 0xFFF)
    return out
