"""Event-camera CD events on the main clock (consumers read them through `stages.clock_sync.api`).

`iter_events_on_main(decoded, synced, sensor)` yields record batches of the sensor's clean CD events (decode's
`<sensor>/cd`: t_us, x, y, p) with `t_ns` (int64 main ns) and `extrapolated` added, in stream order, with
bounded memory. Events whose time lies beyond the clock's extrapolation bound are left out (the stage manifest
counts them). What the stage stored decides where the batches come from, not what they contain:

- `event_strategy: on_read` (default): the stage writes only the camera's clock (`clock/<sensor>`); each decoded
  batch is mapped when read, through `map_cd_batch` (one `MainClock.map` call);
- `event_strategy: rewrite`: the stage wrote `<sensor>/cd` (EVENTS_CD_MAIN) with the same `map_cd_batch`, and
  the batches are read from there.

Both give identical times (tests/stages/clock_sync/test_stage_events.py). Measured with
`bench/bench_clock_sync.py` (2-core shared CPU, 10 M events over 606 s of sensor time): reading the decoded
batches alone 38 M ev/s; mapped on read 23 M ev/s (the numba map kernel alone 62 M ev/s); rewriting, once in
the stage, 5.9 M ev/s, and reading the rewritten stream then 17 M ev/s (a 6-column file 1.8x the size of the
decoded one: 71 vs 40 MB). Mapping on read is faster for every reader and stores nothing, so it is the default.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.progress import progress
from pipeline.shards import ShardSet, open_shards
from schemas.shards import EVENTS_CD_MAIN
from schemas.units import NS_PER_US
from stages.clock_sync.clock_store import main_clock
from stages.clock_sync.main_clock import MainClock

DEFAULT_BATCH_ROWS = 1 << 20


def cd_stream(sensor: str) -> str:
    """Stream name of a camera's CD events (decoded and, with `rewrite`, synced)."""
    return f"{sensor}/cd"


def map_cd_batch(batch: pa.RecordBatch, clock: MainClock) -> tuple[pa.RecordBatch, int, int]:
    """A decoded CD batch with `t_ns`, `extrapolated` (EVENTS_CD_MAIN); also (events left out, extrapolated)."""
    t_us = batch.column("t_us").to_numpy()
    m = clock.map(t_us * NS_PER_US)
    n_drop = int(batch.num_rows - m.ok.sum())
    if n_drop:
        keep = pa.array(np.flatnonzero(m.ok))
        batch = batch.take(keep)
        t_ns, extrapolated = m.t_ns[m.ok], m.extrapolated[m.ok]
    else:
        t_ns, extrapolated = m.t_ns, m.extrapolated
    cols = [batch.column(name) for name in ("t_us", "x", "y", "p")] + [pa.array(t_ns), pa.array(extrapolated)]
    return pa.RecordBatch.from_arrays(cols, schema=EVENTS_CD_MAIN), n_drop, int(extrapolated.sum())


def cd_mapping_counts(decoded: ShardSet, sensor: str, clock: MainClock) -> dict[str, int]:
    """Events, extrapolated and left-out events of an on-read stream, reading only the row groups whose
    t_us statistics reach outside the pulse span (the others are all inside)."""
    lo, hi = clock.span_ns()
    n = n_drop = n_extrap = 0
    files = decoded.parquet_files(cd_stream(sensor))
    for path in progress(files, total=len(files), desc=f"clock_sync {cd_stream(sensor)}", unit="part"):
        f = pq.ParquetFile(path)
        j = f.schema_arrow.get_field_index("t_us")
        for g in range(f.metadata.num_row_groups):
            meta = f.metadata.row_group(g)
            stats = meta.column(j).statistics
            n += meta.num_rows
            if meta.num_rows == 0 or (stats is not None and stats.has_min_max
                                      and stats.min * NS_PER_US >= lo and stats.max * NS_PER_US <= hi):
                continue
            m = clock.map(f.read_row_group(g, columns=["t_us"]).column("t_us").to_numpy() * NS_PER_US)
            n_drop += int((~m.ok).sum())
            n_extrap += int(m.extrapolated[m.ok].sum())
    return {"events": n, "unmapped_events": n_drop, "extrapolated_events": n_extrap}


def _shards(d: str | Path | ShardSet, stage: str) -> ShardSet:
    return d if isinstance(d, ShardSet) else open_shards(d, stage=stage)


def iter_events_on_main(
    decoded: str | Path | ShardSet,
    synced: str | Path | ShardSet,
    sensor: str,
    batch_rows: int = DEFAULT_BATCH_ROWS,
) -> Iterator[pa.RecordBatch]:
    """Batches (EVENTS_CD_MAIN: t_us, x, y, p, t_ns, extrapolated) of `sensor`'s CD events on the main clock.

    decoded: the decode output; synced: the clock_sync output (its clock for `sensor`, or its rewritten events).
    Raises ShardError when `sensor` was not synced (clock_report.json says why).
    """
    dec, syn = _shards(decoded, "decode"), _shards(synced, "clock_sync")
    stream = cd_stream(sensor)
    if stream in syn.streams:
        yield from syn.iter_batches(stream, batch_rows=batch_rows)
        return
    clock = main_clock(syn, sensor)
    for batch in dec.iter_batches(stream, columns=["t_us", "x", "y", "p"], batch_rows=batch_rows):
        yield map_cd_batch(batch, clock)[0]
