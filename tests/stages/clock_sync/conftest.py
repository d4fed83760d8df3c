"""Fixtures of the clock_sync stage tests: decoded and synced recordings (session-scoped), truth helpers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.shards import ShardSet
from stages.clock_sync.config import ClockSyncParams
from stages.simulate import api as sim_api
from tests.helpers.stage_runs import clock_sync, decode_run

SYNC20_DURATION_S = 1200.0
SYNC20_FAULTS = ("spurious_edges", "missed_pps")


@pytest.fixture(scope="session")
def sync20_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 20-minute trigger-only `sync` recording (seed 3) with spurious edges and missed PPS."""
    from stages.simulate.presets import get_preset
    from stages.simulate.run import simulate

    out = tmp_path_factory.mktemp("sync20") / "run"
    simulate(get_preset("sync", SYNC20_DURATION_S), 3, SYNC20_FAULTS, out)
    return out


@pytest.fixture(scope="session")
def sync20_synced(sync20_run: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(decoded, synced) directories of `sync20_run`."""
    decoded = decode_run(sync20_run, tmp_path_factory.mktemp("sync20_decoded") / "decoded")
    out = tmp_path_factory.mktemp("sync20_synced") / "synced"
    clock_sync(decoded, sync20_run, out, ClockSyncParams(qa_figures=False), sync20_run / "truth")
    return decoded, out


class Truth:
    """Truth of a simulated run: clock maps (piecewise-linear knots) and tables."""

    def __init__(self, run: Path) -> None:
        self.run = run
        self.shards: ShardSet = sim_api.open_truth(run)

    def faults(self) -> dict:
        return json.loads((self.run / "truth" / "faults.json").read_text())

    def table(self, name: str) -> dict[str, np.ndarray]:
        t = sim_api.truth_table(self.shards, name)
        return {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}

    def to_main(self, clock: str, t_dev_ns: np.ndarray) -> np.ndarray:
        """True main int64 ns of device times of `clock` (knot interpolation, as the simulator's clocks)."""
        return sim_api.truth_clock(self.shards, clock).to_main(t_dev_ns)

    def to_device(self, clock: str, t_ns: np.ndarray) -> np.ndarray:
        """True device int64 ns of main times on `clock`."""
        return sim_api.truth_clock(self.shards, clock).to_device(t_ns)

    @staticmethod
    def rms_us(err_ns: np.ndarray) -> float:
        """RMS of int64 ns errors, in µs."""
        return float(np.sqrt(np.mean(np.asarray(err_ns, dtype=np.float64) ** 2))) / 1e3

    @staticmethod
    def match(truth_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
        """Index into `truth_keys` of each of `keys` (all must be present exactly)."""
        order = np.argsort(truth_keys, kind="stable")
        j = order[np.clip(np.searchsorted(truth_keys[order], keys), 0, order.size - 1)]
        assert np.array_equal(truth_keys[j], keys), "a synced row has no truth row with the same key"
        return j

    @staticmethod
    def nearest(truth_t: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(N,) the truth time nearest to each of `t`."""
        s = np.sort(truth_t)
        j = np.clip(np.searchsorted(s, t), 1, s.size - 1)
        return np.where(np.abs(s[j] - t) < np.abs(s[j - 1] - t), s[j], s[j - 1])


@pytest.fixture(scope="session")
def truth_of():
    """Factory: run directory -> Truth."""
    return Truth
