"""Event CD events on the main clock: mapping on read and rewriting give identical batches through one API."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from pipeline.errors import ShardError
from pipeline.shards import open_shards
from schemas.shards import EVENTS_CD_MAIN
from stages.clock_sync.api import clock as clock_of
from stages.clock_sync.api import iter_events_on_main
from stages.clock_sync.config import ClockSyncParams
from stages.clock_sync.events_on_main import map_cd_batch
from tests.helpers.stage_runs import clock_sync


@pytest.fixture(scope="module")
def rewritten(mini_run: Path, mini_decoded: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mini_rewrite") / "synced"
    params = ClockSyncParams(event_strategy="rewrite", qa_figures=False)
    assert clock_sync(mini_decoded, mini_run, out, params) == 0
    return out


def _all(batches) -> pa.Table:
    return pa.Table.from_batches(list(batches), schema=EVENTS_CD_MAIN)


def test_on_read_and_rewrite_give_identical_events(mini_decoded: Path, mini_synced: Path, rewritten: Path):
    on_read = open_shards(mini_synced)
    rewrite = open_shards(rewritten)
    assert "event_camera_0/cd" not in on_read.streams
    assert rewrite.streams["event_camera_0/cd"]["rows"] == open_shards(mini_decoded).streams[
        "event_camera_0/cd"]["rows"]
    a = _all(iter_events_on_main(mini_decoded, on_read, "event_camera_0", batch_rows=1 << 18))
    b = _all(iter_events_on_main(mini_decoded, rewrite, "event_camera_0"))
    assert a.num_rows == b.num_rows > 1_000_000
    assert a.equals(b)
    t = a.column("t_ns").to_numpy()
    assert np.all(np.diff(t) >= 0)  # the clean stream is time-ordered, and so is its map
    extrap = a.column("extrapolated").to_numpy()
    assert 0 < extrap.sum() < extrap.size  # the recording starts before the first PPS
    assert on_read.manifest["qa"]["events"]["event_camera_0"]["extrapolated_events"] == int(extrap.sum())
    assert rewrite.manifest["qa"]["events"]["event_camera_0"]["extrapolated_events"] == int(extrap.sum())


def test_map_cd_batch_bounds_and_flags(mini_synced: Path):
    clock = clock_of(open_shards(mini_synced), "event_camera_0")
    lo, hi = clock.span_ns()
    bound = clock.max_extrapolation_ns
    t_us = np.array([lo - bound - 1_000, lo - 5_000, lo, (lo + hi) // 2, hi, hi + bound - 1_000, hi + bound + 1_000])
    t_us = t_us // 1000
    batch = pa.RecordBatch.from_pydict({"t_us": t_us, "x": np.arange(7, dtype=np.uint16),
                                        "y": np.zeros(7, np.uint16), "p": np.ones(7, np.uint8)})
    out, n_drop, n_extrap = map_cd_batch(batch, clock)
    assert n_drop == 2 and n_extrap == 2
    np.testing.assert_array_equal(out.column("x").to_numpy(), [1, 2, 3, 4, 5])
    extrap = out.column("extrapolated").to_numpy(zero_copy_only=False)
    np.testing.assert_array_equal(extrap, [True, False, False, False, True])
    np.testing.assert_array_equal(out.column("t_ns").to_numpy(), clock.fit.map(t_us[1:6] * 1000, bound)[0])


def test_unknown_sensor_is_a_clear_error(mini_decoded: Path, mini_synced: Path):
    with pytest.raises(ShardError, match="no clock for sensor 'event_camera_7'"):
        next(iter_events_on_main(mini_decoded, mini_synced, "event_camera_7"))
