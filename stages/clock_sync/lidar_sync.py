"""Ouster LiDAR on the main clock: per-column times of every scan, the scan index, the Ouster IMU table.

Clock model (`pulses.ouster_pulses`): after the first sync pulse the Ouster timestamp is set to a whole second at
every pulse, so ``t_main = t_dev - c * 1e9`` (c from the TimeStatus polls) to within the oscillator's skew
times the time since the last pulse (<= 100 µs at 100 ppm; RMS about skew / sqrt(3) * 1 s). The stage fits
the implied pulses (t_dev = (s + c) s, t = s) with the Kalman filter, which reproduces that map exactly and
gives the same bounded extrapolation as every other sensor.

Lock. Before the first pulse the timestamps are the free-running oscillator's, which the model cannot map
(they are off by up to 0.5 s). At the lock the timestamp snaps to the whole second ``T_L = (s_0 + c) s``:
forward when the oscillator was behind it, backward when ahead. So in stream order, a time is post-lock iff it
is >= T_L and it comes after the last backward jump (> `lock_jump_ns`, params `lidar_lock_jump_ns`) that lands
in ``[T_L, T_L + 1 s)``. A snap smaller than that is not seen; it costs at most that much error on the few columns
before it.

Before the lock (`PreLockMap`, params `lidar_prelock*`). The column clock is regular: the Ouster fires its
columns on a fixed grid of its oscillator (the lidar mode's period, e.g. 1024x10 -> 1/10240 s), free-running
before the first SYNC_PULSE_IN, and the lock only re-labels that oscillator time (a jump to the whole second
``T_L``). The columns just before and just after the lock are consecutive measurement blocks (column sequence
``n = scan sequence (from frame_id) * W + column``), so a least-squares grid ``t_dev = a + b * n`` with one slope
and a jump at the lock, fitted to the last second of pre-lock columns and the post-lock columns before the next
pulse, measures the jump ``delta`` (locked minus free-running time). Pre-lock column times then go through the
locked clock fit: ``t = F(T_L) + (t_dev + delta - T_L) * r``, where ``F(T_L)`` is the fitted main time of the
lock pulse and ``r = b_main / b`` converts oscillator ns to main ns (``b_main``: main ns per column, a line fitted
to the fit-mapped post-lock columns of the first `lidar_prelock_rate_window_s`, which averages the 1 s
saw-tooth of the pulse-locked timestamps). Those columns are flagged `pre_lock` (and `extrapolated`: they lie
before the first pulse); farther than `max_extrapolation_s` before it they stay unmapped. Estimated error (1
sigma, in the report): ``sqrt(s_delta^2 + s_lock^2 + (s_r * (T_L - t_dev - delta))^2)`` with ``s_delta`` the
jump's standard error from the grid residuals, ``s_lock`` the clock fit's uncertainty at the lock pulse (its
smoothed offset variance plus the filter's measurement variance: the lock happens at the *detected* pulse) and
``s_r`` the rate's standard error (one independent sample per pulse second; 100 ppm, the oscillator bound, with
less than two seconds). A grid whose residual RMS exceeds `lidar_prelock_max_grid_rms_ns`, or no columns on one
side of the lock, leaves the pre-lock columns unmapped with a warning that says why.

Output under `<lidar>/`: `scans/scan_<NNNNNN>.npz` (same names as the decoded scans) with `t_ns` (W,) int64
main time per column, `mapped` (W,) bool (False, and t_ns -1: missing column, pre-lock column that could not be
mapped, or beyond the extrapolation bound; pre-lock times are *negative*, before main second 0, so test `mapped`,
not the sign), `extrapolated` (W,) bool and `pre_lock` (W,) bool (mapped from the free-running clock);
`index/` (`LIDAR_SCAN_INDEX_SYNCED`: the decoded index plus `first_t_ns`, `last_t_ns`, `pre_lock` (the scan has
pre-lock mapped columns), `n_pre_lock_columns` and `n_mapped_columns` (0: no column mapped, first/last_t_ns -1));
`imu/` (the Ouster IMU table with `t_ns`, post-lock rows).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.progress import progress
from pipeline.shards import ShardSet, ShardWriter
from schemas.shards import LIDAR_SCAN_INDEX_MAIN
from schemas.units import NS_PER_S
from stages.clock_sync.config import ClockSyncParams
from stages.clock_sync.main_clock import UNMAPPED_NS, MainClock
from stages.clock_sync.table_sync import TableRule, int_column, sync_table

log = logging.getLogger(__name__)

LOCK_JUMP_NS = ClockSyncParams().lidar_lock_jump_ns  # the default of `lock_jump_ns`
VALID_COLUMN = 1
FRAME_ID_MODULO = 1 << 16
SEGMENT_MARGIN_NS = NS_PER_S // 1000  # post-lock grid columns end this long before the next pulse's snap
MAX_OSCILLATOR_SKEW = 100e-6  # the rate uncertainty when the post-lock span is too short to measure it
LIDAR_SCAN_INDEX_SYNCED = (
    LIDAR_SCAN_INDEX_MAIN.append(pa.field("pre_lock", pa.bool_()))
    .append(pa.field("n_pre_lock_columns", pa.int64()))  # columns mapped from the free-running (pre-lock) clock
    .append(pa.field("n_mapped_columns", pa.int64()))  # columns with a main time (0: first/last_t_ns are -1)
)


def lock_start(t_dev_ns: np.ndarray, valid: np.ndarray, lock_dev_ns: int, lock_jump_ns: int = LOCK_JUMP_NS) -> int:
    """Index (into the stream-ordered (N,) arrays) of the first sample that may be post-lock (see module doc)."""
    idx = np.flatnonzero(valid)
    t = np.asarray(t_dev_ns, dtype=np.int64)[idx]
    if t.size < 2:
        return 0
    land = t[1:]
    jump = (np.diff(t) < -lock_jump_ns) & (land >= lock_dev_ns) & (land < lock_dev_ns + NS_PER_S)
    hits = np.flatnonzero(jump)
    return int(idx[hits[-1] + 1]) if hits.size else 0


def locked_mask(t_dev_ns: np.ndarray, valid: np.ndarray, start: int, lock_dev_ns: int) -> np.ndarray:
    """(N,) bool: valid samples at index >= `start` with time >= the lock time."""
    pos = np.arange(np.asarray(t_dev_ns).size)
    return np.asarray(valid, dtype=bool) & (pos >= start) & (np.asarray(t_dev_ns, dtype=np.int64) >= lock_dev_ns)


@dataclass(frozen=True)
class ScanLock:
    """Where the lock falls in the scan stream: scan sequence number and column of the first post-lock column."""

    scan: int
    column: int

    def mask(self, scan: int, t_dev_ns: np.ndarray, valid: np.ndarray, lock_dev_ns: int) -> np.ndarray:
        """(W,) bool post-lock columns of scan `scan`."""
        if scan < self.scan:
            return np.zeros(np.asarray(valid).size, dtype=bool)
        start = self.column if scan == self.scan else 0
        return locked_mask(t_dev_ns, valid, start, lock_dev_ns)


def _scan_columns(src: ShardSet, stream: str, scan: int) -> tuple[np.ndarray, np.ndarray]:
    d = src.npz(f"{stream}/scans", f"scan_{scan:06d}")
    t = d["t_dev_ns"].astype(np.int64)
    return t, ((d["status"] & VALID_COLUMN) != 0) & (t > 0)


def find_scan_lock(src: ShardSet, stream: str, index: dict[str, np.ndarray], lock_dev_ns: int,
                   lock_jump_ns: int = LOCK_JUMP_NS) -> ScanLock:
    """The lock position among the scans that may hold columns in ``[T_L, T_L + 1 s)`` (found by the index)."""
    first, last, seq = index["first_t_dev_ns"], index["last_t_dev_ns"], index["scan"]
    cand = np.flatnonzero((first >= 0) & (first < lock_dev_ns + NS_PER_S) & (last >= lock_dev_ns - NS_PER_S))
    if cand.size == 0:
        return ScanLock(0, 0)
    times, valids, owner = [], [], []
    for i in range(int(cand[0]), int(cand[-1]) + 1):
        t, v = _scan_columns(src, stream, int(seq[i]))
        times.append(t)
        valids.append(v)
        owner.append(np.stack([np.full(t.size, seq[i]), np.arange(t.size)], axis=1))
    k = lock_start(np.concatenate(times), np.concatenate(valids), lock_dev_ns, lock_jump_ns)
    if k == 0:  # no snap back: the threshold T_L alone separates the pre-lock columns
        return ScanLock(0, 0)
    pos = np.concatenate(owner)[k]
    return ScanLock(int(pos[0]), int(pos[1]))


@dataclass(frozen=True)
class PreLockParams:
    """How pre-lock columns are mapped (`ClockSyncParams.lidar_prelock*`; see the module doc).

    enabled: map them at all (False: they stay unmapped, t_ns -1, as before the lock was modelled).
    rate_window_s: post-lock seconds whose fit-mapped columns give the main-time column period.
    max_grid_rms_ns: the grid across the lock must fit its columns to this RMS, else nothing is mapped.
    lock_var_s2: measurement variance of the lidar clock filter (the lock pulse's detection jitter).
    """

    enabled: bool = True
    rate_window_s: float = 30.0
    max_grid_rms_ns: float = 5000.0
    lock_var_s2: float = 1e-10


def column_period_ns(metadata: dict[str, Any]) -> float:
    """Nominal column period (ns) of an Ouster metadata's lidar mode (`WxR`: W columns per turn, R turns/s)."""
    fmt = metadata.get("lidar_data_format", {})
    mode = str(metadata.get("config_params", {}).get("lidar_mode", ""))
    match = re.fullmatch(r"(\d+)x(\d+)", mode)
    if match:
        cols, rate = int(match.group(1)), int(match.group(2))
    else:
        cols, rate = int(fmt.get("columns_per_frame", 0)), int(fmt.get("fps", 0))
    if cols <= 0 or rate <= 0:
        raise ValueError(f"Ouster metadata has no lidar mode (config_params.lidar_mode {mode!r}); cannot tell "
                         "the column period")
    return NS_PER_S / (cols * rate)


def scan_sequence(frame_id: np.ndarray) -> np.ndarray:
    """(S,) int64 scan numbers from the 16-bit frame ids (a missing scan leaves a gap), 0 for the first."""
    fid = np.asarray(frame_id, dtype=np.int64)
    if fid.size == 0:
        return fid
    steps = np.mod(np.diff(fid), FRAME_ID_MODULO)
    return np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)


def _line_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares y = a + b x (float64, x and y already centred small): (a, b, residual RMS)."""
    xm = float(x.mean())
    dx = x - xm
    b = float(np.dot(dx, y - y.mean()) / np.dot(dx, dx))
    a = float(y.mean() - b * xm)
    resid = y - (a + b * x)
    return a, b, float(np.sqrt(np.mean(resid**2)))


def grid_jump(pre_n: np.ndarray, pre_t_dev_ns: np.ndarray, post_n: np.ndarray, post_t_dev_ns: np.ndarray,
              n_lock: int, lock_dev_ns: int) -> tuple[float, float, float, float]:
    """The timestamp jump at the lock from the column grid on both sides of it.

    pre_n, pre_t_dev_ns: column sequence numbers and free-running timestamps before the lock; post_n,
    post_t_dev_ns: the same after it (before the next pulse). Least squares ``t_dev - T_L = a + b (n - n_L) +
    delta [post]`` (one slope: the oscillator's column period). Returns (delta ns: locked minus free-running
    time, b ns per column, residual RMS ns, standard error of delta ns)."""
    x = np.concatenate([pre_n, post_n]).astype(np.int64) - np.int64(n_lock)
    y = (np.concatenate([pre_t_dev_ns, post_t_dev_ns]).astype(np.int64) - np.int64(lock_dev_ns)).astype(np.float64)
    side = np.concatenate([np.zeros(np.size(pre_n)), np.ones(np.size(post_n))])
    design = np.stack([np.ones(x.size), side, x.astype(np.float64)], axis=1)
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    resid = y - design @ coef
    rms = float(np.sqrt(np.mean(resid**2)))
    cov = np.linalg.inv(design.T @ design) * float(np.sum(resid**2)) / max(x.size - 3, 1)
    return float(coef[1]), float(coef[2]), rms, float(np.sqrt(max(float(cov[1, 1]), 0.0)))


@dataclass(frozen=True)
class PreLockMap:
    """The map of free-running (pre-lock) column times onto the main clock (see the module doc).

    lock_dev_ns: T_L, the locked time of the lock pulse; lock_t_ns: F(T_L), its fitted main time.
    delta_ns: locked minus free-running timestamp at the lock (the jump). column_period_ns: b, oscillator ns per
    column; main_period_ns: b_main, main ns per column. delta_std_ns, lock_std_ns, rate_std: the error terms.
    grid_rms_ns: residual RMS of the grid across the lock. rate_seconds: post-lock seconds of the rate fit.
    """

    lock_dev_ns: int
    lock_t_ns: int
    delta_ns: float
    column_period_ns: float
    main_period_ns: float
    delta_std_ns: float
    lock_std_ns: float
    rate_std: float
    grid_rms_ns: float
    grid_columns: tuple[int, int]
    rate_seconds: float

    @property
    def rate(self) -> float:
        """Main ns per oscillator ns (r = b_main / b)."""
        return self.main_period_ns / self.column_period_ns

    def since_lock_ns(self, t_dev_ns: np.ndarray) -> np.ndarray:
        """(N,) float64 oscillator ns from the lock to free-running times (negative before it)."""
        return (np.asarray(t_dev_ns, dtype=np.int64) - np.int64(self.lock_dev_ns)).astype(np.float64) + self.delta_ns

    def to_main(self, t_dev_ns: np.ndarray) -> np.ndarray:
        """(N,) int64 main ns of free-running (pre-lock) Ouster timestamps."""
        return np.int64(self.lock_t_ns) + np.rint(self.since_lock_ns(t_dev_ns) * self.rate).astype(np.int64)

    def error_std_ns(self, t_dev_ns: np.ndarray) -> np.ndarray:
        """(N,) float64 estimated 1-sigma error (ns) of `to_main`."""
        x = self.since_lock_ns(t_dev_ns)
        return np.sqrt(self.delta_std_ns**2 + self.lock_std_ns**2 + (self.rate_std * x) ** 2)

    def info(self) -> dict[str, Any]:
        """JSON-able description for the manifest and the clock report."""
        return {"method": "column grid across the lock + locked clock fit", "lock_t_dev_ns": self.lock_dev_ns,
                "lock_t_ns": self.lock_t_ns, "jump_ns": round(self.delta_ns, 1),
                "column_period_ns": round(self.column_period_ns, 6), "main_period_ns": round(self.main_period_ns, 6),
                "oscillator_rate_ppm": round((1.0 / self.rate - 1.0) * 1e6, 3),
                "grid_residual_rms_ns": round(self.grid_rms_ns, 3), "grid_columns": list(self.grid_columns),
                "jump_std_ns": round(self.delta_std_ns, 3), "lock_std_us": round(self.lock_std_ns / 1e3, 3),
                "rate_std_ppm": round(self.rate_std * 1e6, 3), "rate_window_s": round(self.rate_seconds, 3)}


class PreLockError(ValueError):
    """The pre-lock columns cannot be mapped (the message says why)."""


@dataclass
class _ScanCache:
    """Column times of the scans the pre-lock fit read, reused by the mapping pass (bounded by the windows)."""

    columns: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]


def fit_prelock(src: ShardSet, stream: str, scans: list[int], seq: np.ndarray, lock: ScanLock, clock: MainClock,
                lock_dev_ns: int, period_ns: float, params: PreLockParams,
                cache: _ScanCache) -> PreLockMap | None:
    """The pre-lock map of the stream (None when no valid column precedes the lock); PreLockError if it cannot
    be fitted. Reads the scans from the first one to `rate_window_s` after the lock (kept in `cache`)."""
    at_lock = clock.map(np.array([lock_dev_ns], np.int64))
    lock_t = int(at_lock.t_ns[0]) if at_lock.ok[0] else None
    cols_per_s = NS_PER_S / period_ns
    pre_n: list[np.ndarray] = []
    pre_d: list[np.ndarray] = []
    post_n: list[np.ndarray] = []
    post_d: list[np.ndarray] = []
    rate_n: list[np.ndarray] = []
    rate_t: list[np.ndarray] = []
    n_lock: int | None = None
    any_pre = False
    max_cached = int(np.ceil((params.rate_window_s + 2.0) * NS_PER_S / (period_ns * 1024)))  # scans (>= W 1024)
    for row, scan in enumerate(scans):
        t_dev, valid = _scan_columns(src, stream, scan)
        locked = lock.mask(scan, t_dev, valid, lock_dev_ns)
        if len(cache.columns) < max_cached:  # bounded: later scans are read again by the mapping pass
            cache.columns[scan] = (t_dev, valid, locked)
        n = seq[row] * t_dev.size + np.arange(t_dev.size, dtype=np.int64)
        pre = valid & ~locked
        if pre.any():
            any_pre = True
            pre_n.append(n[pre])
            pre_d.append(t_dev[pre])
            while len(pre_n) > 1 and pre_n[1][0] < n[-1] - 1.5 * cols_per_s:  # keep the last ~1.5 s
                del pre_n[0], pre_d[0]
        if locked.any():
            if n_lock is None:
                n_lock = int(n[np.flatnonzero(locked)[0]])
            first = locked & (t_dev < lock_dev_ns + NS_PER_S - SEGMENT_MARGIN_NS)
            post_n.append(n[first])
            post_d.append(t_dev[first])
            m = clock.map(t_dev, locked)
            use = m.ok & ~m.extrapolated
            rate_n.append(n[use])
            rate_t.append(m.t_ns[use])
            if n[-1] - n_lock > params.rate_window_s * cols_per_s:
                break
    if not any_pre:
        return None
    if n_lock is None or lock_t is None:
        raise PreLockError("no post-lock column within the clock fit's span follows the pre-lock columns")
    pn, pd_ = np.concatenate(pre_n), np.concatenate(pre_d)
    keep = pn >= n_lock - cols_per_s  # the last second before the lock
    qn, qd = np.concatenate(post_n), np.concatenate(post_d)
    qkeep = qn < n_lock + cols_per_s
    pn, pd_, qn, qd = pn[keep], pd_[keep], qn[qkeep], qd[qkeep]
    if pn.size < 2 or qn.size < 2:
        raise PreLockError(f"the column grid across the lock needs columns on both sides within 1 s of it "
                           f"(found {pn.size} before, {qn.size} after); a gap in the scans hides the lock")
    delta, b, rms, delta_std = grid_jump(pn, pd_, qn, qd, n_lock, lock_dev_ns)
    if rms > params.max_grid_rms_ns:
        raise PreLockError(f"the columns across the lock do not lie on one regular grid (residual RMS {rms:.0f} ns "
                           f"> lidar_prelock_max_grid_rms_ns {params.max_grid_rms_ns:.0f}); scans are not "
                           "consecutive measurement blocks there")
    if abs(b / period_ns - 1.0) > 10 * MAX_OSCILLATOR_SKEW:
        raise PreLockError(f"the column period across the lock is {b:.3f} ns, not the lidar mode's {period_ns:.3f} ns "
                           "(metadata and packets disagree)")
    # main-time column period from the fit-mapped post-lock columns (one independent sample per pulse second)
    rn, rt = np.concatenate(rate_n), np.concatenate(rate_t)
    seconds = (rn.max() - rn.min()) / cols_per_s if rn.size > 1 else 0.0
    if seconds >= 2.0:
        ref_t = int(rt[0])
        _, b_main, r_rms = _line_fit((rn - n_lock).astype(np.float64), (rt - ref_t).astype(np.float64))
        span_ns = seconds * NS_PER_S
        rate_std = r_rms * np.sqrt(12.0 / np.floor(seconds)) / span_ns
    else:  # too short to average the saw-tooth: the fit's own rate, with the oscillator bound as uncertainty
        b_main, rate_std = b * (1.0 + float(clock.fit.skew[0])), MAX_OSCILLATOR_SKEW
    lock_std = float(np.sqrt(max(float(clock.fit.offset_var_s2[0]), 0.0) + params.lock_var_s2)) * NS_PER_S
    return PreLockMap(lock_dev_ns=int(lock_dev_ns), lock_t_ns=lock_t, delta_ns=delta, column_period_ns=b,
                      main_period_ns=float(b_main), delta_std_ns=delta_std,
                      lock_std_ns=lock_std, rate_std=float(rate_std), grid_rms_ns=rms,
                      grid_columns=(int(pn.size), int(qn.size)), rate_seconds=float(seconds))


def sync_scans(src: ShardSet, stream: str, out: ShardWriter, clock: MainClock, lock_dev_ns: int,
               lock_jump_ns: int = LOCK_JUMP_NS, prelock: PreLockParams | None = None,
               period_ns: float | None = None, collect: list[tuple[np.ndarray, np.ndarray]] | None = None,
               ) -> dict[str, Any]:
    """Per-column main times of every scan (pre-lock columns too, see the module doc) and the index with
    first/last t_ns and the pre-lock flags; returns the manifest info (`pre_lock`: the map, its estimated error
    and counts, or `error` when the pre-lock columns could not be mapped; `warnings` to raise in the manifest).

    period_ns: the nominal column period (`column_period_ns` of the metadata); None disables the pre-lock map.
    collect: when given, (t_dev_ns, t_ns) of the mapped pre-lock columns are appended (for the truth accuracy)."""
    prelock = prelock or PreLockParams()
    table = src.read_table(f"{stream}/index")
    index = {name: table.column(name).to_numpy() for name in ("scan", "first_t_dev_ns", "last_t_dev_ns", "frame_id")}
    lock = find_scan_lock(src, stream, index, lock_dev_ns, lock_jump_ns)
    first_t = np.full(table.num_rows, UNMAPPED_NS, dtype=np.int64)
    last_t = np.full(table.num_rows, UNMAPPED_NS, dtype=np.int64)
    pre_flag = np.zeros(table.num_rows, dtype=bool)
    pre_count = np.zeros(table.num_rows, dtype=np.int64)
    mapped_count = np.zeros(table.num_rows, dtype=np.int64)
    n_valid = n_mapped = n_extrap = n_prelock = n_pre_mapped = 0
    scans = index["scan"].tolist()
    seq = scan_sequence(index["frame_id"])
    cache = _ScanCache({})
    warnings: list[str] = []
    pre_info: dict[str, Any] = {}
    pmap: PreLockMap | None = None
    if prelock.enabled and period_ns is not None and scans:
        try:
            pmap = fit_prelock(src, stream, scans, seq, lock, clock, lock_dev_ns, period_ns, prelock, cache)
        except PreLockError as err:
            pre_info["error"] = str(err)
            warnings.append(f"{stream}: pre-lock columns left unmapped: {err}")
    elif not prelock.enabled:
        pre_info["error"] = "disabled (lidar_prelock: false)"
    pre_err: list[np.ndarray] = []
    for row, scan in progress(enumerate(scans), total=len(scans), desc=f"clock_sync {stream} scans", unit="scan"):
        if scan in cache.columns:
            t_dev, valid, locked = cache.columns.pop(scan)
        else:
            t_dev, valid = _scan_columns(src, stream, scan)
            locked = lock.mask(scan, t_dev, valid, lock_dev_ns)
        m = clock.map(t_dev, locked)
        t_ns, extrapolated, ok = m.t_ns, m.extrapolated & m.ok, m.ok
        pre = valid & ~locked
        is_pre = np.zeros(t_dev.size, dtype=bool)
        if pmap is not None and pre.any():
            t_pre = pmap.to_main(t_dev[pre])
            within = pmap.lock_dev_ns - (t_dev[pre] + np.int64(round(pmap.delta_ns))) <= clock.max_extrapolation_ns
            idx = np.flatnonzero(pre)[within]
            t_ns, extrapolated, ok = t_ns.copy(), extrapolated.copy(), ok.copy()
            t_ns[idx], extrapolated[idx], ok[idx], is_pre[idx] = t_pre[within], True, True, True
            pre_err.append(pmap.error_std_ns(t_dev[idx]))
            if collect is not None:
                collect.append((t_dev[idx], t_ns[idx]))
        out.write_npz(f"{stream}/scans", f"scan_{scan:06d}", t_ns=t_ns, extrapolated=extrapolated, pre_lock=is_pre,
                      mapped=ok)
        good = np.flatnonzero(ok)
        if good.size:
            first_t[row], last_t[row] = t_ns[good[0]], t_ns[good[-1]]
        pre_flag[row], pre_count[row], mapped_count[row] = bool(is_pre.any()), int(is_pre.sum()), good.size
        n_valid += int(valid.sum())
        n_prelock += int(pre.sum())
        n_pre_mapped += int(is_pre.sum())
        n_mapped += good.size
        n_extrap += int(extrapolated[good].sum())
    out.table(f"{stream}/index", LIDAR_SCAN_INDEX_SYNCED).append(
        table.append_column("first_t_ns", pa.array(first_t)).append_column("last_t_ns", pa.array(last_t))
        .append_column("pre_lock", pa.array(pre_flag)).append_column("n_pre_lock_columns", pa.array(pre_count))
        .append_column("n_mapped_columns", pa.array(mapped_count))
    )
    pre_info.update(columns=n_prelock, mapped_columns=n_pre_mapped, scans=int(pre_flag.sum()))
    if pmap is not None:
        pre_info.update(pmap.info())
        if pre_err:
            e = np.concatenate(pre_err)
            pre_info.update(estimated_error_rms_us=round(float(np.sqrt(np.mean(e**2))) / 1e3, 3),
                            estimated_error_max_us=round(float(e.max()) / 1e3, 3))
    if n_prelock > n_pre_mapped and "error" not in pre_info:
        pre_info["note"] = (f"{n_prelock - n_pre_mapped} pre-lock columns lie more than max_extrapolation_s before "
                            "the lock and stay unmapped")
    return {"clock": clock.name, "t_ns_from": "column t_dev_ns (pulse-locked model; pre-lock: column grid across "
            "the lock)", "scans": table.num_rows,
            "valid_columns": n_valid, "mapped_columns": n_mapped, "prelock_columns": n_prelock,
            "unmapped_columns": n_valid - n_mapped, "extrapolated_columns": n_extrap,
            "lock": {"t_dev_ns": lock_dev_ns, "scan": lock.scan, "column": lock.column},
            "pre_lock": pre_info, "warnings": warnings}


def imu_rule(src: ShardSet, stream: str, sensor: str, lock_dev_ns: int, lock_jump_ns: int = LOCK_JUMP_NS) -> TableRule:
    """Rule of the Ouster IMU table: its `t_dev_ns`, post-lock rows only (lock found over the whole table)."""
    t = src.read_table(stream, ["t_dev_ns"]).column("t_dev_ns").to_numpy().astype(np.int64)
    start = lock_start(t, t > 0, lock_dev_ns, lock_jump_ns)
    offset = [0]

    def times(batch: pa.RecordBatch) -> tuple[np.ndarray, np.ndarray]:
        v, ok = int_column(batch, "t_dev_ns")
        pos = offset[0] + np.arange(v.size)
        offset[0] += v.size
        return v, ok & (v > 0) & (pos >= start) & (v >= lock_dev_ns)

    return TableRule(sensor, "t_dev_ns (pulse-locked model)", times, False)


def sync_imu(src: ShardSet, stream: str, out: ShardWriter, sensor: str, clock: MainClock, lock_dev_ns: int,
             lock_jump_ns: int = LOCK_JUMP_NS, batch_rows: int = 1 << 20) -> dict[str, Any]:
    """The Ouster IMU table with main times (post-lock rows)."""
    return sync_table(src, stream, out, imu_rule(src, stream, sensor, lock_dev_ns, lock_jump_ns), clock, batch_rows)
