"""Coded-PPS decode: assign each sensor pulse its main second (int64) or reject it with a reason.

Protocol (``schemas.rig.PpsProtocol``, from the rig bundle; the numbers below are the firmware's defaults):
main second ``s`` carries ``k = (s + 1) mod block_s`` when that is <= ``max_code`` (256, 6), so a code gives
``s mod block_s`` (k = 1..6 -> 0..5, k = 0 -> 255); the block index ``s // block_s`` is not coded.
Observables: event cameras code k in the pulse width (``wide_base + k * wide_step``: 20 + 10 k ms, plain
``base_pulse``: 10 ms); IMU and FLIR in the interval from the first to the second rising edge of a split pulse
(``split_rise_base + k * split_rise_step``: 30 + 10 k ms, plain pulses have one edge). Every width and interval
the decoder classifies against is computed from the protocol; the tolerances are ``config.CodedPpsParams``.

Algorithm (offline, whole stream)
    1. Classify each pulse: code k, no code (plain, or width unknown), or bad code (rejected ``bad_code``).
       For split pulses, an edge 30 + 10 k ms after an earlier edge is that edge's code edge (``code_edge``).
    2. Chain the pulses on the 1 s grid in device time. A pulse joins a chain when it lies within
       ``grid_tol_ns + rate_uncertainty * gap`` of a whole number of (robustly estimated) device seconds after
       the chain's last member; otherwise it starts a chain (a chain whose tolerance would exceed
       ``max_grid_tol_ns``, or a one- or two-pulse chain quiet for ``stale_short_chain_ns``, takes no more).
       Gaps and missed PPS are bridged (integer steps),
       pulses off the grid (spurious) end in short chains without codes (``off_grid``), and two pulses on one
       grid slot keep the one nearer the prediction (``duplicate``).
    3. Realign at every coded run: each run (coded members within ``run_span_s``) votes ``s mod block_s`` for its
       chain; it counts when at least ``min_votes`` codes agree and beat every other value. Coded members
       that disagree are ``code_mismatch``, and so are the codes of a weak run (< ``realign_votes``) that
       disagrees with the nearest strong run (spurious edges that happen to pair into codes). If two strong
       runs of one chain disagree (the codes really shifted), the pulses between them are rejected
       (``conflict``) and each side follows its run; before the first and after the last run the nearest
       run holds (back-fill).
    4. Block index, per anchored segment in time order: by dead reckoning from the last assigned pulse;
       from ``approx_t_ns`` (coarse main time per pulse, error < 100 s, e.g. the host-clock map of the
       record times) when given (a disagreement with dead reckoning leaves the segment unanchored); else
       the first segment is block 0 iff its first pulse falls in the first coded run (s < max_code) and
       ``assume_first_block`` (the sensor was recording before START, as on the rig). The rest is
       ``unanchored``.
    A pulse is assigned only through an unbroken grid chain to an agreeing coded run, so it is on the right
    second or rejected; a stream that starts mid-recording needs ``approx_t_ns``. A spurious pulse within
    ``grid_tol_ns`` of an empty (missed) slot takes that slot: right second, wrong time by up to the
    tolerance, which the Kalman gate of ``kalman.fit_clock`` is there to reject.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from schemas.rig import PpsProtocol
from schemas.units import NS_PER_MS, NS_PER_S
from stages.clock_sync.config import CodedPpsParams

logger = logging.getLogger(__name__)

DEFAULT_PROTOCOL = PpsProtocol()
DEFAULT_PARAMS = CodedPpsParams()

CODE_NONE = -1
CODE_BAD = -2

OK = 0
CODE_EDGE = 1
BAD_CODE = 2
OFF_GRID = 3
DUPLICATE = 4
UNANCHORED = 5
CONFLICT = 6
CODE_MISMATCH = 7
STATUS_NAMES = {
    OK: "ok",
    CODE_EDGE: "code_edge",
    BAD_CODE: "bad_code",
    OFF_GRID: "off_grid",
    DUPLICATE: "duplicate",
    UNANCHORED: "unanchored",
    CONFLICT: "conflict",
    CODE_MISMATCH: "code_mismatch",
}
_PENDING = -1


@dataclass(frozen=True)
class PulseDecode:
    """Decode result per input pulse/edge (input order).

    t_dev_ns: (N,) int64; second: (N,) int64 main second, -1 unless status is OK; status: (N,) int8
    (``STATUS_NAMES``); code: (N,) int8 decoded code (0..6, -1 none, -2 bad).
    """

    t_dev_ns: np.ndarray
    second: np.ndarray
    status: np.ndarray
    code: np.ndarray

    @property
    def assigned(self) -> np.ndarray:
        """(N,) bool: pulses with a main second."""
        return self.status == OK

    def accepted(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_dev_ns, t_ns) int64 of assigned pulses sorted by device time; t_ns = second * 1e9."""
        m = self.assigned
        order = np.argsort(self.t_dev_ns[m], kind="stable")
        return self.t_dev_ns[m][order], self.second[m][order] * NS_PER_S

    def counts(self) -> dict[str, int]:
        """Number of pulses per status name."""
        return {name: int((self.status == st).sum()) for st, name in STATUS_NAMES.items()}

    def missed_seconds(self) -> np.ndarray:
        """(M,) int64 seconds between the first and last assigned second that have no assigned pulse."""
        s = np.unique(self.second[self.assigned])
        if s.size == 0:
            return s
        return np.setdiff1d(np.arange(s[0], s[-1] + 1, dtype=np.int64), s)


def code_second_mod(code: np.ndarray, protocol: PpsProtocol = DEFAULT_PROTOCOL) -> np.ndarray:
    """``s mod block_s`` of the second carrying code ``k`` (0..max_code): (k - 1) mod block_s."""
    return np.mod(np.asarray(code, dtype=np.int64) - 1, protocol.block_s)


def classify_widths(width_ns: np.ndarray, tol_ns: int = DEFAULT_PARAMS.width_tol_ns,
                    protocol: PpsProtocol = DEFAULT_PROTOCOL) -> np.ndarray:
    """(N,) int8 codes of wide pulses: k for ``wide_base + k * wide_step`` ms (20 + 10 k), -1 for the plain
    ``base_pulse`` ms (10) or an unknown width (< 0), else -2 (each within ``tol_ns``)."""
    w = np.asarray(width_ns, dtype=np.int64)
    base, step = protocol.wide_base_ms * NS_PER_MS, protocol.wide_step_ms * NS_PER_MS
    k = np.rint((w - base) / step).astype(np.int64)
    coded = (k >= 0) & (k <= protocol.max_code) & (np.abs(w - (base + step * k)) <= tol_ns)
    plain = (np.abs(w - protocol.base_pulse_ms * NS_PER_MS) <= tol_ns) | (w < 0)
    return np.where(coded, k, np.where(plain, CODE_NONE, CODE_BAD)).astype(np.int8)


def pair_split_edges(edge_t_dev_ns: np.ndarray, tol_ns: int = DEFAULT_PARAMS.interval_tol_ns,
                     protocol: PpsProtocol = DEFAULT_PROTOCOL) -> tuple[np.ndarray, np.ndarray]:
    """Pair split-pulse rising edges (sorted int64 ns).

    Returns (code int8, is_code_edge bool): an edge gets code k when a later unpaired edge follows it by
    ``split_rise_base + k * split_rise_step`` ms (30 + 10 k, +-tol); that later edge is its code edge. Unpaired
    edges have code -1.
    """
    t = np.asarray(edge_t_dev_ns, dtype=np.int64)
    code = np.full(t.size, CODE_NONE, dtype=np.int8)
    second_edge = np.zeros(t.size, dtype=bool)
    base, step = protocol.split_rise_base_ms * NS_PER_MS, protocol.split_rise_step_ms * NS_PER_MS
    max_code = protocol.max_code
    lo = base - tol_ns
    hi = base + step * max_code + tol_ns
    starts = np.searchsorted(t, t + lo, side="left")
    stops = np.searchsorted(t, t + hi, side="right")
    for i in range(t.size):
        if second_edge[i]:
            continue
        for j in range(int(starts[i]), int(stops[i])):
            if second_edge[j]:
                continue
            d = int(t[j] - t[i])
            k = round((d - base) / step)
            if 0 <= k <= max_code and abs(d - (base + step * k)) <= tol_ns:
                code[i] = k
                second_edge[j] = True
                break
    return code, second_edge


class _Chain:
    """Pulses on one device-time grid: member indices, their times and relative seconds."""

    __slots__ = ("idx", "r", "t")

    def __init__(self, i: int, t: int) -> None:
        self.idx = [i]
        self.t = [t]
        self.r = [0]

    def period_and_base(self, rate_window: int, base_window: int) -> tuple[float, float, bool]:
        """(device ns per main second, robust device time of the last slot, has a rate estimate): medians over
        the last `rate_window` members' periods and the last `base_window` members' predictions."""
        n = len(self.t)
        if n == 1:
            return float(NS_PER_S), float(self.t[0]), False
        t = self.t[-rate_window:]
        r = self.r[-rate_window:]
        periods = sorted((t[i + 1] - t[i]) / (r[i + 1] - r[i]) for i in range(len(t) - 1))
        p = _median(periods)
        r_last = r[-1]
        base = _median(sorted(t[i] + (r_last - r[i]) * p for i in range(max(0, len(t) - base_window), len(t))))
        return p, base, True


def _median(sorted_vals: list[float]) -> float:
    m = len(sorted_vals)
    return sorted_vals[m // 2] if m % 2 else 0.5 * (sorted_vals[m // 2 - 1] + sorted_vals[m // 2])


def _build_chains(t: np.ndarray, cand: np.ndarray, status: np.ndarray, cfg: CodedPpsParams) -> list[_Chain]:
    chains: list[_Chain] = []
    open_chains: list[_Chain] = []
    for i in np.flatnonzero(cand):
        ti = int(t[i])
        best: tuple[int, float, _Chain, int, float] | None = None
        still_open = []
        for ch in open_chains:
            gap = ti - ch.t[-1]
            p, base, rated = ch.period_and_base(cfg.rate_window, cfg.base_window)
            unc = (cfg.rate_tol_ppm if rated else cfg.max_skew_ppm) * 1e-6
            tol = cfg.grid_tol_ns + unc * gap
            if tol > cfg.max_grid_tol_ns or (len(ch.t) <= 2 and gap > cfg.stale_short_chain_ns):
                continue
            still_open.append(ch)
            n = round((ti - base) / p)
            if n < 0 or (n == 0 and len(ch.t) == 1):
                continue
            resid = ti - (base + n * p)
            if abs(resid) > tol:
                continue
            key = (len(ch.t), -abs(resid))
            if best is None or key > (best[0], best[1]):
                best = (len(ch.t), -abs(resid), ch, n, base)
        open_chains = still_open
        if best is None:
            ch = _Chain(int(i), ti)
            chains.append(ch)
            open_chains.append(ch)
            continue
        _, neg_abs, ch, n, base = best
        if n > 0:
            ch.idx.append(int(i))
            ch.t.append(ti)
            ch.r.append(ch.r[-1] + n)
        elif -neg_abs < abs(ch.t[-1] - base):
            status[ch.idx[-1]] = DUPLICATE
            ch.idx[-1] = int(i)
            ch.t[-1] = ti
        else:
            status[i] = DUPLICATE
    return chains


@dataclass
class _Segment:
    chain_id: int
    members: np.ndarray  # indices into the pulse arrays
    rel: np.ndarray  # relative seconds within the chain
    offset: int  # s mod block_s of relative second 0


@dataclass(frozen=True)
class _Run:
    first: int  # relative second of the first agreeing code
    last: int  # relative second of the last agreeing code
    offset: int  # s mod block_s of relative second 0
    votes: int
    members: np.ndarray  # pulse indices of the agreeing codes


def _coded_runs(
    members: np.ndarray, rel: np.ndarray, code: np.ndarray, status: np.ndarray, cfg: CodedPpsParams,
    protocol: PpsProtocol,
) -> list[_Run]:
    """Coded runs of one chain with >= min_votes agreeing codes; disagreeing codes become mismatches."""
    coded = code[members] >= 0
    if not coded.any():
        return []
    cm, cr = members[coded], rel[coded]
    votes = np.mod(code_second_mod(code[cm], protocol) - cr, protocol.block_s)
    bounds = np.flatnonzero(np.diff(cr) > cfg.run_span_s) + 1
    runs = []
    for sl_m, sl_r, sl_v in zip(
        np.split(cm, bounds), np.split(cr, bounds), np.split(votes, bounds), strict=True
    ):
        vals, counts = np.unique(sl_v, return_counts=True)
        order = np.argsort(-counts, kind="stable")
        top = int(counts[order[0]])
        runner_up = int(counts[order[1]]) if vals.size > 1 else 0
        if top < cfg.min_votes or top <= runner_up:
            continue
        off = int(vals[order[0]])
        agree = sl_v == off
        status[sl_m[~agree]] = CODE_MISMATCH
        runs.append(_Run(int(sl_r[agree][0]), int(sl_r[agree][-1]), off, top, sl_m[agree]))
    return runs


def _consistent_runs(runs: list[_Run], status: np.ndarray, cfg: CodedPpsParams) -> list[_Run]:
    """Drop weak runs (< realign_votes) that disagree with the nearest strong run, or, without strong runs,
    with each other; their codes become mismatches. Strong runs that disagree are kept (a realignment)."""
    strong = [r for r in runs if r.votes >= cfg.realign_votes]
    keep: list[_Run] = []
    if strong:
        for r in runs:
            nearest = min(strong, key=lambda st: abs(st.first - r.first))
            if r.votes >= cfg.realign_votes or r.offset == nearest.offset:
                keep.append(r)
    elif len({r.offset for r in runs}) == 1:
        keep = runs
    for r in runs:
        if not any(r is k for k in keep):
            status[r.members] = CODE_MISMATCH
    return keep


def _segments(
    chains: list[_Chain], code: np.ndarray, status: np.ndarray, cfg: CodedPpsParams, protocol: PpsProtocol
) -> list[_Segment]:
    segs: list[_Segment] = []
    for cid, ch in enumerate(chains):
        members = np.asarray(ch.idx, dtype=np.int64)
        rel = np.asarray(ch.r, dtype=np.int64)
        runs = _consistent_runs(_coded_runs(members, rel, code, status, cfg, protocol), status, cfg)
        if not runs:
            continue
        groups: list[list[_Run]] = [[runs[0]]]
        for run in runs[1:]:
            if run.offset == groups[-1][-1].offset:
                groups[-1].append(run)
            else:
                groups.append([run])
        for gi, g in enumerate(groups):
            start = np.iinfo(np.int64).min if gi == 0 else g[0].first
            stop = np.iinfo(np.int64).max if gi == len(groups) - 1 else g[-1].last
            if gi > 0:
                between = (rel > groups[gi - 1][-1].last) & (rel < g[0].first)
                status[members[between]] = CONFLICT
            sel = (rel >= start) & (rel <= stop)
            segs.append(_Segment(cid, members[sel], rel[sel], g[0].offset))
        if len(groups) > 1:
            logger.warning(
                "chain %d: coded runs disagree on the second (%d groups); pulses between rejected",
                cid,
                len(groups),
            )
    return segs


def _resolve_blocks(
    segs: list[_Segment],
    t: np.ndarray,
    approx: np.ndarray | None,
    status: np.ndarray,
    second: np.ndarray,
    cfg: CodedPpsParams,
    protocol: PpsProtocol,
) -> None:
    block_s = protocol.block_s
    segs = sorted(segs, key=lambda sg: int(t[sg.members[0]]))
    prev: tuple[int, int] | None = None  # (device time, second) of the last assigned pulse
    for n_seg, sg in enumerate(segs):
        base = sg.offset + sg.rel  # seconds for block 0
        block: int | None = None
        if prev is not None:
            # dead reckoning from the last assigned pulse (error << 128 s for any realistic gap)
            est = prev[1] + (int(t[sg.members[0]]) - prev[0]) / NS_PER_S
            block = int(np.rint((est - int(base[0])) / block_s))
        if approx is not None:
            cand = np.rint((approx[sg.members] - base * NS_PER_S) / (block_s * NS_PER_S)).astype(np.int64)
            vals, counts = np.unique(cand, return_counts=True)
            from_approx = int(vals[np.argmax(counts)])
            if counts.max() < cand.size:
                logger.warning(
                    "approx_t_ns disagrees on the block for %d of %d pulses; majority block %d kept",
                    cand.size - int(counts.max()),
                    cand.size,
                    from_approx,
                )
            if block is not None and block != from_approx:
                logger.warning(
                    "segment at device %d ns: approx_t_ns gives block %d, dead reckoning %d; left unanchored",
                    int(t[sg.members[0]]),
                    from_approx,
                    block,
                )
                continue
            block = from_approx
        elif n_seg == 0 and cfg.assume_first_block and int(base[0]) <= protocol.max_code - 1:
            block = 0
        if block is None:
            continue
        sec = base + block_s * block
        pending = status[sg.members] == _PENDING
        second[sg.members[pending]] = sec[pending]
        status[sg.members[pending]] = OK
        last = int(np.flatnonzero(pending)[-1]) if pending.any() else None
        if last is not None:
            prev = (int(t[sg.members[last]]), int(sec[last]))


def _final_checks(t: np.ndarray, code: np.ndarray, status: np.ndarray, second: np.ndarray,
                  protocol: PpsProtocol) -> None:
    ok = np.flatnonzero(status == OK)
    coded = ok[code[ok] >= 0]
    bad = coded[code_second_mod(code[coded], protocol) != np.mod(second[coded], protocol.block_s)]
    status[bad] = CODE_MISMATCH
    ok = np.flatnonzero(status == OK)
    ok = ok[np.argsort(t[ok], kind="stable")]
    s = second[ok]
    # Keep seconds strictly increasing with device time; later repeats of a second are conflicts.
    run_max = np.maximum.accumulate(s)
    clash = np.concatenate([[False], s[1:] <= run_max[:-1]])
    if clash.any():
        logger.warning("%d pulses break the second order; rejected as conflicts", int(clash.sum()))
        status[ok[clash]] = CONFLICT
    second[status != OK] = -1


def _assign(
    t: np.ndarray, code: np.ndarray, status: np.ndarray, approx: np.ndarray | None, cfg: CodedPpsParams,
    protocol: PpsProtocol,
) -> PulseDecode:
    """Run steps 2-4 on pulses sorted by time; ``status`` holds pre-rejections (others ``_PENDING``)."""
    second = np.full(t.size, -1, dtype=np.int64)
    cand = status == _PENDING
    chains = _build_chains(t, cand, status, cfg)
    segs = _segments(chains, code, status, cfg, protocol)
    _resolve_blocks(segs, t, approx, status, second, cfg, protocol)
    in_short = np.zeros(t.size, dtype=bool)
    anchored_chain = {sg.chain_id for sg in segs}
    for cid, ch in enumerate(chains):
        if cid not in anchored_chain and len(ch.idx) <= 2:
            in_short[ch.idx] = True
    pending = status == _PENDING
    status[pending & in_short] = OFF_GRID
    status[pending & ~in_short] = UNANCHORED
    _final_checks(t, code, status, second, protocol)
    return PulseDecode(t_dev_ns=t, second=second, status=status, code=code)


def _sorted_inputs(
    t_dev_ns: np.ndarray, approx_t_ns: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    t = np.asarray(t_dev_ns, dtype=np.int64)
    if approx_t_ns is not None:
        approx = np.asarray(approx_t_ns, dtype=np.int64)
        if approx.shape != t.shape:
            raise ValueError(f"approx_t_ns has shape {approx.shape}, expected {t.shape} (one per pulse)")
    else:
        approx = None
    order = np.argsort(t, kind="stable")
    return order, t[order], (approx[order] if approx is not None else None)


def _unsort(order: np.ndarray, res: PulseDecode) -> PulseDecode:
    inv = np.empty_like(order)
    inv[order] = np.arange(order.size)
    return PulseDecode(res.t_dev_ns[inv], res.second[inv], res.status[inv], res.code[inv])


def _log(kind: str, res: PulseDecode) -> None:
    c = res.counts()
    logger.info(
        "%s decode: %s; %d missed seconds", kind, {k: v for k, v in c.items() if v}, res.missed_seconds().size
    )


def decode_width_coded(
    rise_t_dev_ns: np.ndarray,
    width_ns: np.ndarray,
    approx_t_ns: np.ndarray | None = None,
    params: CodedPpsParams = DEFAULT_PARAMS,
    protocol: PpsProtocol = DEFAULT_PROTOCOL,
) -> PulseDecode:
    """Decode width-coded pulses (event cameras): (N,) int64 rise device ns and width ns (-1 unknown)."""
    w = np.asarray(width_ns, dtype=np.int64)
    if w.shape != np.shape(rise_t_dev_ns):
        raise ValueError(f"width_ns has shape {w.shape}, expected {np.shape(rise_t_dev_ns)}")
    order, t, approx = _sorted_inputs(rise_t_dev_ns, approx_t_ns)
    code = classify_widths(w[order], params.width_tol_ns, protocol)
    status = np.where(code == CODE_BAD, BAD_CODE, _PENDING).astype(np.int8)
    res = _unsort(order, _assign(t, code, status, approx, params, protocol))
    _log("width-coded", res)
    return res


def decode_split_coded(
    edge_t_dev_ns: np.ndarray,
    approx_t_ns: np.ndarray | None = None,
    params: CodedPpsParams = DEFAULT_PARAMS,
    protocol: PpsProtocol = DEFAULT_PROTOCOL,
) -> PulseDecode:
    """Decode split-pulse rising edges (IMU, FLIR): (N,) int64 device ns of every rising edge."""
    order, t, approx = _sorted_inputs(edge_t_dev_ns, approx_t_ns)
    code, is_code_edge = pair_split_edges(t, params.interval_tol_ns, protocol)
    status = np.where(is_code_edge, CODE_EDGE, _PENDING).astype(np.int8)
    res = _unsort(order, _assign(t, code, status, approx, params, protocol))
    _log("split-coded", res)
    return res
