"""Per-sensor PPS pulse extraction from what the rig records (device clocks, int64 ns).

Event cameras (``event_pulses``)
    External-trigger events (t µs, edge 0/1, channel id). The SilkyEvCam trigger input is inverted relative
    to the Teensy line (the reference pipeline treats ``edge == 0`` as the leading edge), so the leading edge
    value is decided from the data: pulses are at most the protocol's widest pulse (80 ms) wide and 1 s apart,
    so the gap from a leading edge to the next opposite edge is short (< ``max_leading_gap_ns``, half a second
    unless set, ``config.leading_gap_ns``) and from a trailing edge long. The real fixture bag
    (event_camera_codecs ``test_data_evt3_trigger``) shows edge 0 followed by edge 1 after 2 ms: edge 0 leads.

FLIR (``flir_edges``)
    Convention: ``camera_time`` (the chunk timestamp) is the **end of exposure**, so the exposure starts at
    ``camera_time - exposure_time_us * 1000``. ``line_status`` is sampled at exposure end
    (ExposureEndLineStatusAll); bit 2 is Line2 = RGB_1HZ. Frames are triggered at 100 Hz by RGB_L, which is
    phase-locked to the PPS, so the frame whose exposure starts at a RGB_1HZ rising edge is the only frame of
    that 10 ms pulse that sees the line high. A rising edge of bit 2 (a high frame after an observed low
    frame) therefore gives the pulse's device time as that frame's exposure start.

VectorNav (``imu_edges``)
    ``timesyncin`` is the time since the last SyncIn (rising) edge, so every sample gives the exact edge time
    ``timestartup - timesyncin``; a new edge is where that value changes. ``host_edge_times`` gives the host
    (bag record) time of each edge as the minimum over its samples of ``record - timesyncin``.

Ouster (``ouster_pulses``)
    Model (SYNC_PULSE_IN; simulated by ``stages.simulate.clocks.PulseLockedClock``): the timestamp clock runs
    free until the first sync pulse; from then on, at every pulse the timestamp is set to the nearest whole
    second and between pulses it advances on the internal oscillator. Hence pulse ``s`` (main second) sits at
    device time ``(s + c) * 1e9`` for a constant integer ``c`` and ``t_main = t_dev - c * 1e9`` within
    skew * 1 s (<= 100 µs). ``c`` is found from TimeStatus polls: a locked poll at device time ``ts`` follows
    the pulse at ``floor(ts / 1 s)``; its main second comes from a coarse main time of the poll (the host map
    of its record time), or, without one, from the reference's assumption that the first locked poll comes
    less than 1 s after the pulse of main second 0.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from schemas.units import NS_PER_S, NS_PER_US
from stages.clock_sync.config import PulseParams, leading_gap_ns

logger = logging.getLogger(__name__)

DEFAULTS = PulseParams()
FLIR_LINE2_BIT = 2  # the rig's wiring: RGB_1HZ is the FLIR's Line2


def _check_same_length(**arrays: np.ndarray) -> int:
    sizes = {name: np.asarray(a).size for name, a in arrays.items()}
    if len(set(sizes.values())) > 1:
        raise ValueError(f"input arrays differ in length: {sizes}; pass one value per record")
    return next(iter(sizes.values()))


def detect_leading_edge(t_us: np.ndarray, edge: np.ndarray,
                        max_leading_gap_ns: int = leading_gap_ns(DEFAULTS)) -> int:
    """Edge value (0 or 1) that starts a pulse: the one followed by a short gap (median < `max_leading_gap_ns`)
    to the next opposite edge.

    Raises ValueError when the data cannot tell (fewer than one pair, or both gaps long/short).
    """
    t = np.asarray(t_us, dtype=np.int64)
    e = np.asarray(edge).astype(np.int8)
    change = np.flatnonzero(e[1:] != e[:-1])
    gaps: dict[int, list[int]] = {0: [], 1: []}
    for i in change:
        gaps[int(e[i])].append(int(t[i + 1] - t[i]) * NS_PER_US)
    med = {v: (float(np.median(g)) if g else None) for v, g in gaps.items()}
    short = [v for v, m in med.items() if m is not None and m < max_leading_gap_ns]
    long_ = [v for v, m in med.items() if m is None or m >= max_leading_gap_ns]
    if len(short) != 1 or len(long_) != 1:
        raise ValueError(
            f"cannot decide the trigger leading edge from median gaps {med} ns (edge -> next opposite edge); "
            "pass leading_edge=0 or 1 explicitly"
        )
    return short[0]


def event_pulses(
    trig_t_us: np.ndarray,
    trig_edge: np.ndarray,
    trig_id: np.ndarray,
    channel: int | None = None,
    leading_edge: int | None = None,
    dup_window_us: int = DEFAULTS.trigger_dup_window_us,
    max_leading_gap_ns: int = leading_gap_ns(DEFAULTS),
) -> tuple[np.ndarray, np.ndarray]:
    """Pair event-camera trigger edges into pulses.

    trig_t_us: (N,) int64 µs sensor time; trig_edge: (N,) 0/1; trig_id: (N,) channel ids. channel: which id
    carries the PPS (default: the only id, or the most frequent one). leading_edge: edge value of the pulse
    start (default: ``detect_leading_edge`` with ``max_leading_gap_ns``). An edge repeating the previous edge's
    value within ``dup_window_us`` is a duplicate report and dropped. Returns (rise_t_dev_ns int64, width_ns int64) per
    leading edge, width -1 when the next edge is not a trailing edge (it was lost).
    """
    _check_same_length(trig_t_us=trig_t_us, trig_edge=trig_edge, trig_id=trig_id)
    t = np.asarray(trig_t_us, dtype=np.int64)
    e = np.asarray(trig_edge).astype(np.int8)
    ids = np.asarray(trig_id)
    if t.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if channel is None:
        vals, counts = np.unique(ids, return_counts=True)
        channel = int(vals[np.argmax(counts)])
        if vals.size > 1:
            logger.info("trigger ids %s present; using the most frequent id %d", vals.tolist(), channel)
    sel = ids == channel
    t, e = t[sel], e[sel]
    order = np.argsort(t, kind="stable")
    t, e = t[order], e[order]
    keep = np.concatenate([[True], (e[1:] != e[:-1]) | (np.diff(t) > dup_window_us)])
    n_dup = int((~keep).sum())
    if n_dup:
        logger.info("dropped %d repeated trigger edges on channel %d", n_dup, channel)
    t, e = t[keep], e[keep]
    lead = detect_leading_edge(t, e, max_leading_gap_ns) if leading_edge is None else int(leading_edge)
    if lead not in (0, 1):
        raise ValueError(f"leading_edge={leading_edge} must be 0 or 1")
    starts = np.flatnonzero(e == lead)
    nxt = starts + 1
    has_trail = nxt < t.size
    has_trail[has_trail] = e[nxt[has_trail]] != lead
    width = np.full(starts.size, -1, dtype=np.int64)
    width[has_trail] = (t[nxt[has_trail]] - t[starts[has_trail]]) * NS_PER_US
    return t[starts] * NS_PER_US, width


def flir_edges(
    camera_time_ns: np.ndarray, exposure_time_us: np.ndarray, line_status: np.ndarray
) -> np.ndarray:
    """(M,) int64 device ns of RGB_1HZ rising edges: exposure start of each frame whose Line2 bit rises.

    camera_time_ns: (N,) chunk timestamps (end of exposure), frame order; exposure_time_us: (N,) µs;
    line_status: (N,) uint8 ExposureEndLineStatusAll. The first frame has no known previous state and never
    counts as an edge.
    """
    _check_same_length(
        camera_time_ns=camera_time_ns, exposure_time_us=exposure_time_us, line_status=line_status
    )
    cam = np.asarray(camera_time_ns, dtype=np.int64)
    if cam.size and np.any(np.diff(cam) <= 0):
        raise ValueError("camera_time_ns is not strictly increasing; pass frames in capture order")
    bit = (np.asarray(line_status).astype(np.int64) >> FLIR_LINE2_BIT) & 1
    rise = np.flatnonzero((bit[1:] == 1) & (bit[:-1] == 0)) + 1
    return cam[rise] - np.asarray(exposure_time_us, dtype=np.int64)[rise] * NS_PER_US


def _imu_edge_values(timestartup_ns: np.ndarray, timesyncin_ns: np.ndarray) -> np.ndarray:
    ts = np.asarray(timestartup_ns, dtype=np.int64)
    tsi = np.asarray(timesyncin_ns, dtype=np.int64)
    return ts - tsi


def imu_edges(
    timestartup_ns: np.ndarray, timesyncin_ns: np.ndarray, same_edge_tol_ns: int = DEFAULTS.imu_same_edge_tol_ns
) -> np.ndarray:
    """(M,) int64 device ns (VectorNav timestartup clock) of SyncIn edges: ``timestartup - timesyncin``.

    A new edge starts where that value moves by more than ``same_edge_tol_ns``; samples with
    ``timesyncin == 0`` or an edge time <= 0 (no edge seen since boot) are ignored. Edge time of a group is
    its first sample's value.
    """
    _check_same_length(timestartup_ns=timestartup_ns, timesyncin_ns=timesyncin_ns)
    edge = _imu_edge_values(timestartup_ns, timesyncin_ns)
    valid = (np.asarray(timesyncin_ns, dtype=np.int64) > 0) & (edge > 0)
    edge = edge[valid]
    if edge.size == 0:
        return edge
    new = np.concatenate([[True], np.abs(np.diff(edge)) > same_edge_tol_ns])
    return edge[new]


def host_edge_times(
    record_ns: np.ndarray,
    timestartup_ns: np.ndarray,
    timesyncin_ns: np.ndarray,
    edge_t_dev_ns: np.ndarray,
    window_ns: int = DEFAULTS.host_edge_window_ns,
    same_edge_tol_ns: int = DEFAULTS.imu_same_edge_tol_ns,
) -> np.ndarray:
    """(M,) int64 host-clock ns of each IMU edge in ``edge_t_dev_ns`` (from ``imu_edges``), -1 if unseen.

    record_ns: (N,) bag record times of the IMU time messages. For every sample within ``window_ns`` after its
    edge, ``record - timesyncin`` is the host time of the edge plus that sample's record latency; the minimum
    over the samples is kept (the latency floor, about a ms, instead of the median of several ms).
    """
    _check_same_length(record_ns=record_ns, timestartup_ns=timestartup_ns, timesyncin_ns=timesyncin_ns)
    rec = np.asarray(record_ns, dtype=np.int64)
    tsi = np.asarray(timesyncin_ns, dtype=np.int64)
    edge_dev = np.asarray(edge_t_dev_ns, dtype=np.int64)
    sample_edge = _imu_edge_values(timestartup_ns, timesyncin_ns)
    out = np.full(edge_dev.size, -1, dtype=np.int64)
    if edge_dev.size == 0:
        return out
    j = np.clip(np.searchsorted(edge_dev, sample_edge - same_edge_tol_ns, side="left"), 0, edge_dev.size - 1)
    match = (np.abs(edge_dev[j] - sample_edge) <= same_edge_tol_ns) & (tsi > 0) & (tsi <= window_ns)
    est = rec[match] - tsi[match]
    jm = j[match]
    big = np.iinfo(np.int64).max
    best = np.full(edge_dev.size, big, dtype=np.int64)
    np.minimum.at(best, jm, est)
    seen = best != big
    out[seen] = best[seen]
    return out


@dataclass(frozen=True)
class OusterPulses:
    """Ouster sync pulses implied by TimeStatus polls.

    second_offset: c, the Ouster whole second of main second 0's pulse. t_dev_ns, second: (P,) int64 pulses
    seen by consistent locked polls, unique and increasing. n_polls_locked, n_polls_rejected: poll counts.
    """

    second_offset: int
    t_dev_ns: np.ndarray
    second: np.ndarray
    n_polls_locked: int
    n_polls_rejected: int

    def to_main(self, t_dev_ns: np.ndarray) -> np.ndarray:
        """Ouster timestamp (after lock) -> main int64 ns: ``t_dev - c * 1e9`` (error <= skew * 1 s)."""
        return ouster_to_main(t_dev_ns, self.second_offset)


def ouster_to_main(t_dev_ns: np.ndarray, second_offset: int) -> np.ndarray:
    """Main int64 ns of Ouster timestamps recorded after the first sync-pulse lock."""
    return np.asarray(t_dev_ns, dtype=np.int64) - np.int64(second_offset) * NS_PER_S


def ouster_pulses(
    timestamp_time_ns: np.ndarray,
    sync_pulse_locked: np.ndarray,
    approx_t_ns: np.ndarray | None = None,
) -> OusterPulses:
    """Ouster pulse device times from TimeStatus polls (see the module doc for the clock model).

    timestamp_time_ns: (N,) int64 Ouster time at each poll; sync_pulse_locked: (N,) bool; approx_t_ns: (N,)
    int64 coarse main time of each poll (e.g. the host fit of its record time; needs error < 0.4 s).
    Without it, the first locked poll is assumed to follow the pulse of main second 0 by less than 1 s.
    """
    _check_same_length(timestamp_time_ns=timestamp_time_ns, sync_pulse_locked=sync_pulse_locked)
    ts = np.asarray(timestamp_time_ns, dtype=np.int64)
    locked = np.asarray(sync_pulse_locked, dtype=bool)
    if not locked.any():
        raise ValueError(f"none of the {locked.size} TimeStatus polls has sync_pulse_locked: the Ouster never "
                         "locked to a SYNC_PULSE_IN pulse, so its free-running timestamps cannot be put on the main "
                         "clock; check the LIDAR line's wiring and timestamp_mode TIME_FROM_SYNC_PULSE_IN")
    n_dev = np.floor_divide(ts[locked], NS_PER_S)
    if approx_t_ns is None:
        seconds = n_dev - n_dev[0]
        c_all = np.full(n_dev.size, n_dev[0], dtype=np.int64)
    else:
        _check_same_length(timestamp_time_ns=ts, approx_t_ns=approx_t_ns)
        approx = np.asarray(approx_t_ns, dtype=np.int64)[locked]
        sub = ts[locked] - n_dev * NS_PER_S
        seconds = np.rint((approx - sub) / NS_PER_S).astype(np.int64)
        c_all = n_dev - seconds
    vals, counts = np.unique(c_all, return_counts=True)
    c = int(vals[np.argmax(counts)])
    good = c_all == c
    n_rej = int((~good).sum())
    if n_rej:
        logger.warning("%d of %d locked Ouster polls disagree with the second offset %d", n_rej, good.size, c)
    sec = np.unique(seconds[good])
    return OusterPulses(c, (sec + c) * NS_PER_S, sec, int(locked.sum()), n_rej)
