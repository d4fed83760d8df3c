"""Read API of the simulate stage's truth: the one module other stages import from `stages.simulate`.

A simulated run is the simulate output directory (`raw/`: `bag/`, `rig/`, `truth/`, `_manifest.json`);
`truth/README.md` in it describes every truth table. Times are int64 ns: `t_ns` on the main clock,
`t_dev_ns` on a device's own clock.

- `open_truth(path)`: the run (its manifest checked), from the run directory or its `truth/` directory;
- `truth_table(run, name, columns)`: a truth table (`trajectory`, `imu`, `cam0/frames`, `clocks/imu`, ...);
- `recording_span_ns(run)`: [start, end) main ns of the recording;
- `truth_clock(run, clock)`: a device clock's exact map (`KnotClock`: `to_main`, `to_device`) for the clock
  names of `truth/clocks/` (the rig's sensor names and `host`; `lidar` is the Ouster's free-running oscillator);
- `ouster_timestamp_clock(run)`: the Ouster's pulse-locked timestamp clock (what it reports after the lock:
  `to_main`, `to_device`, `lock_t_ns`), rebuilt from its oscillator and `truth/clocks/lidar_locked.json`
  (ValueError when the Ouster never locked, fault `lidar_sync_unplugged`); before the lock its timestamps are the
  oscillator's, so `truth_clock(run, "lidar").to_main(t_dev_ns)` is the true main time of a pre-lock column
  (within 1 ns; the column's own time is also in `truth/lidar/scans`, `column_t_ns`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa

from pipeline.shards import MANIFEST_NAME, ShardSet, open_shards
from stages.simulate.clocks import KnotClock, PulseLockedClock

TRUTH = "truth"
OUSTER_OSCILLATOR = "lidar"


def open_truth(path: str | Path) -> ShardSet:
    """The simulated run at `path` (the simulate output, or its `truth/` directory); ShardError if incomplete."""
    path = Path(path)
    if path.name == TRUTH and not (path / MANIFEST_NAME).is_file() and (path.parent / MANIFEST_NAME).is_file():
        path = path.parent
    return open_shards(path, stage="simulate")


def truth_table(run: ShardSet, name: str, columns: list[str] | None = None) -> pa.Table:
    """Truth table `truth/<name>` (see truth/README.md for names and columns)."""
    return run.read_table(f"{TRUTH}/{name}", columns)


def truth_clocks(run: ShardSet) -> list[str]:
    """Names of the device clocks with a truth map (`truth/clocks/<name>`)."""
    prefix = f"{TRUTH}/clocks/"
    return sorted(s[len(prefix):] for s, r in run.streams.items() if s.startswith(prefix) and r["kind"] == "parquet")


def truth_clock(run: ShardSet, clock: str) -> KnotClock:
    """The exact map of device clock `clock` (int64 ns both ways, piecewise linear through its knots)."""
    knots = truth_table(run, f"clocks/{clock}", ["t_dev_ns", "t_ns"])
    return KnotClock(knots.column("t_dev_ns").to_numpy(), knots.column("t_ns").to_numpy())


def ouster_timestamp_clock(run: ShardSet) -> PulseLockedClock:
    """The Ouster's timestamp clock in SYNC_PULSE_IN mode (valid from `lock_t_ns` on; before it, the oscillator)."""
    lock = json.loads(run.file(f"{TRUTH}/clocks", "lidar_locked.json").read_text())
    if not lock["pulse_detect_t_ns"]:
        raise ValueError(f"{run.directory}: the Ouster never locked to a sync pulse (fault lidar_sync_unplugged); "
                         f"its timestamps are the free-running oscillator's: use truth_clock(run, "
                         f"{OUSTER_OSCILLATOR!r})")
    return PulseLockedClock(truth_clock(run, OUSTER_OSCILLATOR), np.asarray(lock["pulse_detect_t_ns"], np.int64),
                            np.asarray(lock["pulse_second"], np.int64))


def recording_span_ns(run: ShardSet) -> tuple[int, int]:
    """[start, end) main int64 ns of the recording (the simulate manifest's `bag` info)."""
    info = run.streams["bag"]["info"]
    return int(info["t_start_ns"]), int(info["t_end_ns"])
