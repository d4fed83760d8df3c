"""Matching decoded events to the simulator's `is_noise` truth, streaming (noise_truth.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.errors import ShardError
from stages.events.noise_truth import DenoiseScore, NoiseTruth


def truth_dir(tmp_path: Path, n: int = 5000) -> tuple[Path, dict[str, np.ndarray]]:
    rng = np.random.default_rng(0)
    cols: dict[str, np.ndarray] = {
            "t_ns": np.zeros(n, np.int64), "t_us": np.sort(rng.integers(0, 20_000, n)).astype(np.int64),
            "x": rng.integers(0, 320, n).astype(np.uint16), "y": rng.integers(0, 240, n).astype(np.uint16),
            "p": rng.integers(0, 2, n).astype(np.uint8), "is_noise": rng.random(n) < 0.1}
    d = tmp_path / "truth" / "cam" / "cd"
    d.mkdir(parents=True)
    table = pa.table(cols)
    pq.write_table(table.slice(0, n // 2), d / "part-00000.parquet")
    pq.write_table(table.slice(n // 2), d / "part-00001.parquet")
    return tmp_path / "truth", cols


def label_all(truth: NoiseTruth, cols: dict[str, np.ndarray], idx: np.ndarray, size: int) -> tuple[np.ndarray, ...]:
    noise, matched = [], []
    for s in range(0, idx.size, size):
        j = idx[s:s + size]
        a, b = truth.labels(cols["t_us"][j], cols["x"][j], cols["y"][j], cols["p"][j])
        noise.append(a)
        matched.append(b)
    return np.concatenate(noise), np.concatenate(matched)


@pytest.mark.parametrize("size", [5000, 333, 1])
def test_every_event_gets_its_label(tmp_path: Path, size: int) -> None:
    root, cols = truth_dir(tmp_path)
    noise, matched = label_all(NoiseTruth(root, "cam", batch_rows=700), cols, np.arange(5000), size)
    assert matched.all()
    keys = list(zip(cols["t_us"], cols["x"], cols["y"], cols["p"]))
    first: dict[tuple, bool] = {}
    for k, v in zip(keys, cols["is_noise"]):
        first.setdefault(k, v)
    # the exact row where the stream is aligned; with a duplicate key in a fallback, the first truth row
    assert (noise == cols["is_noise"]).mean() > 0.999
    assert all(n == first[k] or n == v for n, k, v in zip(noise, keys, cols["is_noise"]))


def test_missing_truth_rows_and_foreign_events(tmp_path: Path) -> None:
    root, cols = truth_dir(tmp_path)
    idx = np.delete(np.arange(5000), np.arange(0, 5000, 7))  # the decoder lost every 7th event
    noise, matched = label_all(NoiseTruth(root, "cam", batch_rows=1000), cols, idx, 500)
    assert matched.all()
    np.testing.assert_array_equal(noise, cols["is_noise"][idx])
    t = NoiseTruth(root, "cam")
    n, m = t.labels(np.array([0, 5]), np.array([999, 999], np.uint16), np.array([0, 0], np.uint16),
                    np.array([0, 0], np.uint8))
    assert not m.any() and not n.any()


def test_score_rates() -> None:
    s = DenoiseScore()
    s.add(np.array([1, 1, 0, 0, 0], bool), np.array([1, 1, 1, 1, 0], bool), np.array([0, 1, 1, 0, 1], bool))
    assert s.rates() == {"noise_removed_rate": 0.5, "signal_kept_rate": 0.5} and s.unmatched == 1


def test_missing_truth_table_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ShardError, match="no truth event table"):
        NoiseTruth(tmp_path, "cam")
