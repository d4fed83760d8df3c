"""Writing the readouts: chunked NPZ shards of (C, H, W) float16 frames and the frames table, per camera.

Layout in the stage output (names shared with the read API):

- `<camera>/bank/frames_NNNNNN.npz`: `frames` (n, C, H, W) float16, the gamma-corrected, normalised bank
  (`filter_bank.tone_map`), and `t_ns` (n,) int64; `frames_per_shard` frames per file (the last one fewer);
- `<camera>/frames/` (Parquet, `FRAMES_SCHEMA`): one row per frame, in time order: `t_ns` (sample time, main ns),
  `shard`, `index` (frame i of a camera is row i, member `index` of shard `shard`), `events` (events that entered
  the bank since the previous frame), `in_span` (the sample lies within the camera's event span), `rgb_frame`
  (the left RGB frame the sample is paired with or nearest to, -1 none), `lidar_scan` (-1 for `readout: rate`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import pyarrow as pa

from pipeline.shards import ShardWriter
from stages.events.filter_bank import tone_map
from stages.events.params import EventsParams
from stages.events.readout import SampleTable, nearest

BANK_STREAM = "bank"
GEOMETRY_STREAM = "geometry"
FRAMES_TABLE = "frames"
FRAMES_SCHEMA = pa.schema([
    ("t_ns", pa.int64()),
    ("shard", pa.int32()),
    ("index", pa.int32()),
    ("events", pa.int64()),
    ("in_span", pa.bool_()),
    ("rgb_frame", pa.int64()),
    ("lidar_scan", pa.int64()),
])


class PreviewSink(Protocol):
    """Takes preview readouts (`preview.PreviewWriter`)."""

    def preview(self, index: int, t_ns: int, z: np.ndarray) -> None: ...


def shard_name(shard: int) -> str:
    """NPZ shard name (without .npz) of shard number `shard`."""
    return f"frames_{shard:06d}"


class FrameShardWriter:
    """`camera_run.FrameSink` that tone-maps each output readout and writes it (module docstring); previews are
    passed on to `preview` (or dropped when None)."""

    def __init__(self, shards: ShardWriter, camera: str, params: EventsParams, samples: SampleTable,
                 rgb_t_ns: np.ndarray | None = None, rgb_frame: np.ndarray | None = None,
                 preview: PreviewSink | None = None) -> None:
        self.shards, self.camera, self.params, self.samples = shards, camera, params, samples
        self.rgb_t_ns = np.asarray(rgb_t_ns if rgb_t_ns is not None else [], dtype=np.int64)
        self.rgb_frame = np.asarray(rgb_frame if rgb_frame is not None else [], dtype=np.int64)
        self.preview_sink = preview
        self.table = shards.table(f"{camera}/{FRAMES_TABLE}", FRAMES_SCHEMA)
        self._frames: list[np.ndarray] = []
        self._times: list[int] = []
        self._rows: list[tuple[int, int, int, int, bool, int, int]] = []
        self.shard = 0
        self.count = 0
        self.written: list[tuple[int, int, int, int]] = []  # (t_ns, shard, index, rgb_frame) per frame, for QA
        self.clipped_values = 0

    def _pairing(self, index: int, t_ns: int) -> tuple[int, int]:
        if self.params.readout == "lidar" and index < len(self.samples):
            return int(self.samples.rgb_frame[index]), int(self.samples.lidar_scan[index])
        if self.rgb_t_ns.size:
            j = int(nearest(self.rgb_t_ns, np.array([t_ns]))[0])
            return int(self.rgb_frame[j]), -1
        return -1, -1

    def output(self, index: int, t_ns: int, z: np.ndarray, events_since: int, in_span: bool) -> None:
        """Tone-map and buffer one frame; a full buffer becomes an NPZ shard."""
        frame, clipped = tone_map(z, self.params.gamma, self.params.norm)
        self.clipped_values += clipped
        rgb, scan = self._pairing(index, t_ns)
        self._rows.append((t_ns, self.shard, len(self._frames), events_since, in_span, rgb, scan))
        self.written.append((t_ns, self.shard, len(self._frames), rgb))
        self._frames.append(frame)
        self._times.append(t_ns)
        self.count += 1
        if len(self._frames) >= self.params.frames_per_shard:
            self._flush()

    def preview(self, index: int, t_ns: int, z: np.ndarray) -> None:
        """Hand a preview readout to the preview writer."""
        if self.preview_sink is not None:
            self.preview_sink.preview(index, t_ns, z)

    def _flush(self) -> None:
        if not self._frames:
            return
        self.shards.write_npz(f"{self.camera}/{BANK_STREAM}", shard_name(self.shard),
                              frames=np.stack(self._frames), t_ns=np.asarray(self._times, dtype=np.int64))
        cols = list(zip(*self._rows))
        self.table.append({name: np.asarray(col) for name, col in zip(FRAMES_SCHEMA.names, cols)})
        self._frames, self._times, self._rows = [], [], []
        self.shard += 1

    def close(self) -> None:
        """Write the last, partial shard (and create the empty table when there was no frame)."""
        self._flush()
