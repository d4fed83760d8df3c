"""Names of the embedding output, shared by the writer (`stage`) and the read API (`api`).

- `steps/` (Parquet, `STEPS_SCHEMA`): one row per step of the lattice (`stages.windows.steps`), in time order:
  `step`, `scan`, `scan_t_ns` (-1 missing), `rgb_frame`, `t_ns` (the step time: the RGB frame's mid-exposure time
  on the main clock), `event_frame` (-1 none), `window_start_t_ns` (first step time of the window ending here, -1
  none), `embedded`, `reason` ("" when embedded, else why not: a broken step's reason
  (`stages.windows.steps.BREAKS`), `warming_up` while fewer than T unbroken steps lead to it, `imu_gap`),
  `shard` / `index` (where its row of `pooled` lies, -1 none).
- `pooled/shard_NNNNN/pooled.npy` float32 (n, M, dim): per embedded step, per modality of the model (`modalities`
  in the manifest info, table order), the mean over that modality's window tokens of the encoder's output (after
  its final norm, every tube visible).
- `latency/` (Parquet, `LATENCY_SCHEMA`): `step`, `latency_ms` (wall time of the encoder step, the frames'
  model inputs already made) for every step the encoder ran. The one product that differs between runs.
"""

from __future__ import annotations

import pyarrow as pa

STAGE_NAME = "embed"
STEPS_TABLE = "steps"
POOLED_STREAM = "pooled"
LATENCY_TABLE = "latency"
POOLED_ARRAY = "pooled.npy"

STEPS_SCHEMA = pa.schema([
    ("step", pa.int64()),
    ("scan", pa.int64()),
    ("scan_t_ns", pa.int64()),
    ("rgb_frame", pa.int64()),
    ("t_ns", pa.int64()),
    ("event_frame", pa.int64()),
    ("window_start_t_ns", pa.int64()),
    ("embedded", pa.bool_()),
    ("reason", pa.string()),
    ("shard", pa.int64()),
    ("index", pa.int64()),
])

LATENCY_SCHEMA = pa.schema([("step", pa.int64()), ("latency_ms", pa.float64())])
