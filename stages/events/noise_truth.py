"""Scoring the denoiser on the simulator's truth: which decoded events are noise (`truth/<camera>/cd`, `is_noise`).

The truth table holds every CD event the simulator rendered, before encoding, in sensor-time order (`t_us`
non-decreasing), with `t_us`, `x`, `y`, `p` exactly as a decoder outputs them. Decoded events are matched to it,
streaming: the truth is read in batches only as far as the decoded events have got. A batch that is exactly the
next truth rows (a clean recording) is matched row by row; otherwise by the key (t_us, x, y, p) (keys use the
rank of t_us in the buffer, so any span fits; among duplicate keys the first truth row wins). Rows older than the
newest decoded event are dropped, so memory stays bounded by a batch or two. An event with no truth row is
counted `unmatched` and left out of the rates.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from pipeline.errors import ShardError

TRUTH_COLUMNS = ["t_us", "x", "y", "p", "is_noise"]


def _pixel_key(x: np.ndarray, y: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(N,) int64 key of (y, x, p) below 2^33 (x, y are uint16)."""
    return ((np.asarray(y, np.int64) << 16 | np.asarray(x, np.int64)) << 1) | (np.asarray(p, np.int64) & 1)


@dataclass
class DenoiseScore:
    """Counts of the denoiser against truth; rates over matched events that reached the filter."""

    noise: int = 0
    noise_removed: int = 0
    signal: int = 0
    signal_kept: int = 0
    unmatched: int = 0

    def add(self, is_noise: np.ndarray, matched: np.ndarray, keep: np.ndarray) -> None:
        """Add one batch: is_noise, matched, keep (N,) bool."""
        noise = matched & is_noise
        signal = matched & ~is_noise
        self.noise += int(noise.sum())
        self.noise_removed += int((noise & ~keep).sum())
        self.signal += int(signal.sum())
        self.signal_kept += int((signal & keep).sum())
        self.unmatched += int((~matched).sum())

    def rates(self) -> dict[str, float]:
        """noise_removed_rate and signal_kept_rate (NaN when there was none of that class)."""
        return {"noise_removed_rate": self.noise_removed / self.noise if self.noise else float("nan"),
                "signal_kept_rate": self.signal_kept / self.signal if self.signal else float("nan")}

    def counts(self) -> dict[str, int]:
        """The raw counts (for the manifest)."""
        return {"truth_noise_events": self.noise, "truth_noise_removed": self.noise_removed,
                "truth_signal_events": self.signal, "truth_signal_kept": self.signal_kept,
                "truth_unmatched_events": self.unmatched}


@dataclass
class NoiseTruth:
    """Streaming `is_noise` labels of one camera's events from `truth_dir/<camera>/cd/part-*.parquet`."""

    truth_dir: Path
    camera: str
    batch_rows: int = 1 << 20
    _batches: Iterator[dict[str, np.ndarray]] | None = field(default=None, init=False, repr=False)
    _buf: dict[str, np.ndarray] = field(default_factory=dict, init=False, repr=False)
    _done: bool = field(default=False, init=False, repr=False)

    def __post_init__(self) -> None:
        directory = Path(self.truth_dir) / self.camera / "cd"
        parts = sorted(directory.glob("part-*.parquet"))
        if not parts:
            raise ShardError(f"{directory}: no truth event table (part-*.parquet); pass the simulator's truth/ "
                             "directory as --truth, or leave it out to skip the denoise accuracy")
        self._batches = self._iter(parts)
        self._buf = {c: np.empty(0, dtype=np.int64) for c in TRUTH_COLUMNS}

    def _iter(self, parts: list[Path]) -> Iterator[dict[str, np.ndarray]]:
        for path in parts:
            for b in pq.ParquetFile(path).iter_batches(batch_size=self.batch_rows, columns=TRUTH_COLUMNS):
                yield {c: b.column(c).to_numpy(zero_copy_only=False) for c in TRUTH_COLUMNS}

    def _extend(self, until_us: int) -> None:
        """Read truth batches until the buffer reaches past `until_us` (or the truth ends)."""
        assert self._batches is not None
        pieces = [self._buf]
        while not self._done and (pieces[-1]["t_us"].size == 0 or pieces[-1]["t_us"][-1] <= until_us):
            nxt = next(self._batches, None)
            if nxt is None:
                self._done = True
                break
            pieces.append(nxt)
        if len(pieces) > 1:
            self._buf = {c: np.concatenate([p[c] for p in pieces]) for c in TRUTH_COLUMNS}

    def _aligned(self, b: dict[str, np.ndarray], t_us: np.ndarray, x: np.ndarray, y: np.ndarray,
                 p: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Fast path: the batch is the next n truth rows exactly (a clean recording); None otherwise."""
        n = np.asarray(t_us).size
        if b["t_us"].size < n:
            return None
        if not (np.array_equal(b["t_us"][:n], t_us) and np.array_equal(b["x"][:n], x)
                and np.array_equal(b["y"][:n], y) and np.array_equal(b["p"][:n], p)):
            return None
        is_noise = np.asarray(b["is_noise"][:n], dtype=bool)
        self._buf = {c: v[n:] for c, v in b.items()}
        return is_noise, np.ones(n, dtype=bool)

    def labels(self, t_us: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(is_noise, matched), each (N,) bool, for a batch of decoded events in stream order."""
        n = np.asarray(t_us).size
        if n == 0:
            return np.zeros(0, bool), np.zeros(0, bool)
        lo, hi = int(np.min(t_us)), int(np.max(t_us))
        self._extend(hi)
        b = self._buf
        keep_from = int(np.searchsorted(b["t_us"], lo, side="left"))
        b = {c: v[keep_from:] for c, v in b.items()}
        fast = self._aligned(b, t_us, x, y, p)
        if fast is not None:
            return fast
        bt = b["t_us"]  # non-decreasing: its distinct values without a sort (np.unique hashes: 10x slower)
        times = bt[np.concatenate(([True], bt[1:] != bt[:-1]))] if bt.size else bt
        tk = np.searchsorted(times, b["t_us"]).astype(np.int64) << 33 | _pixel_key(b["x"], b["y"], b["p"])
        order = np.argsort(tk, kind="stable")
        tk = tk[order]
        rank = np.clip(np.searchsorted(times, t_us), 0, max(times.size - 1, 0))
        q = rank.astype(np.int64) << 33 | _pixel_key(x, y, p)
        j = np.clip(np.searchsorted(tk, q), 0, max(tk.size - 1, 0))
        if tk.size:
            matched = (tk[j] == q) & (times[rank] == np.asarray(t_us))
            is_noise = np.asarray(b["is_noise"], dtype=bool)[order][j]
        else:
            matched = is_noise = np.zeros(n, bool)
        # rows at the newest decoded time may still match the next batch; older ones never will
        drop_to = int(np.searchsorted(b["t_us"], hi, side="left"))
        self._buf = {c: v[drop_to:] for c, v in b.items()}
        return is_noise & matched, matched
