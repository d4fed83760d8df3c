"""Read API of the events output: the one module other stages (windows, tokenizers, report) import from here.

    bank = EventFrames("data/mini/events", "event_camera_0")
    len(bank), bank.t_ns                     # frames, (N,) int64 sample times (main ns), sorted
    z = bank.frame(10)                       # (C, H, W) float16: gamma-corrected, normalised filter bank
    i = bank.index_at(t_ns)                  # the frame sampled at exactly t_ns (KeyError if none)
    i = bank.nearest(t_ns)                   # the frame nearest t_ns
    for row, z in bank.between(t0, t1): ...  # frames with t0 <= t_ns < t1
    bank.K, bank.rect_R_cam, bank.lut        # the rectified camera and the raw-pixel -> rectified table

`cameras(events_dir)` lists the cameras with frames. Frames are read one NPZ shard at a time (the last one is
cached), so memory stays at one shard whatever the sequence length.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import ShardError
from pipeline.shards import ShardSet, open_shards
from stages.events.frame_store import BANK_STREAM, FRAMES_TABLE, GEOMETRY_STREAM, shard_name

__all__ = ["EventFrames", "cameras", "open_events"]

STAGE_NAME = "events"
Events = str | Path | ShardSet


def open_events(events: Events) -> ShardSet:
    """The events output, validated (ShardError when incomplete or another stage's)."""
    return events if isinstance(events, ShardSet) else open_shards(events, stage=STAGE_NAME)


def cameras(events: Events) -> list[str]:
    """Event cameras with a frames table, sorted."""
    suffix = f"/{FRAMES_TABLE}"
    return sorted(s[: -len(suffix)] for s, r in open_events(events).streams.items()
                  if s.endswith(suffix) and r["kind"] == "parquet")


class EventFrames:
    """The filter-bank frames of one camera (see the module docstring)."""

    def __init__(self, events: Events, camera: str) -> None:
        self.shards = open_events(events)
        if f"{camera}/{FRAMES_TABLE}" not in self.shards.streams:
            raise ShardError(f"{self.shards.directory}: no frames of camera {camera!r} (cameras with frames: "
                             f"{cameras(self.shards)}); check the name or the events stage's warnings")
        self.camera = camera
        table = self.shards.read_table(f"{camera}/{FRAMES_TABLE}")
        self.table: dict[str, np.ndarray] = {c: table[c].to_numpy() for c in table.column_names}
        self.t_ns: np.ndarray = self.table["t_ns"]
        geo = self.shards.npz(f"{camera}/{GEOMETRY_STREAM}", GEOMETRY_STREAM)
        self.K: np.ndarray = geo["K"]
        self.rect_R_cam: np.ndarray = geo["rect_R_cam"]
        self.lut: np.ndarray = geo["lut"]
        self._cached: tuple[int, np.ndarray] | None = None

    def __len__(self) -> int:
        return int(self.t_ns.size)

    @property
    def info(self) -> dict[str, Any]:
        """The manifest's info of the camera (geometry, event span, readout mode)."""
        return dict(self.shards.streams[f"{self.camera}/{FRAMES_TABLE}"]["info"])

    def row(self, index: int) -> dict[str, Any]:
        """The frames-table row of frame `index` (t_ns, shard, index, events, in_span, rgb_frame, lidar_scan)."""
        self._check(index)
        return {k: v[index].item() for k, v in self.table.items()}

    def _check(self, index: int) -> None:
        if not 0 <= index < len(self):
            raise IndexError(f"{self.shards.directory}/{self.camera}: frame {index} of {len(self)}")

    def frame(self, index: int) -> np.ndarray:
        """(C, H, W) float16 frame `index`."""
        self._check(index)
        shard, member = int(self.table["shard"][index]), int(self.table["index"][index])
        if self._cached is None or self._cached[0] != shard:
            self._cached = (shard, self.shards.npz(f"{self.camera}/{BANK_STREAM}", shard_name(shard))["frames"])
        return self._cached[1][member]

    def index_at(self, t_ns: int) -> int:
        """Index of the frame sampled exactly at `t_ns` (KeyError when there is none)."""
        j = int(np.searchsorted(self.t_ns, t_ns))
        if j >= len(self) or int(self.t_ns[j]) != int(t_ns):
            raise KeyError(f"{self.camera}: no frame at t_ns = {t_ns} (use nearest())")
        return j

    def nearest(self, t_ns: int) -> int:
        """Index of the frame whose sample time is nearest `t_ns` (ties: the earlier)."""
        if len(self) == 0:
            raise IndexError(f"{self.shards.directory}/{self.camera}: no frames")
        j = int(np.clip(np.searchsorted(self.t_ns, t_ns), 1, max(len(self) - 1, 1)))
        if len(self) == 1:
            return 0
        return j if abs(int(self.t_ns[j]) - t_ns) < abs(t_ns - int(self.t_ns[j - 1])) else j - 1

    def at_time(self, t_ns: int) -> np.ndarray:
        """The frame sampled exactly at `t_ns` ((C, H, W) float16)."""
        return self.frame(self.index_at(t_ns))

    def between(self, t_start_ns: int, t_end_ns: int) -> Iterator[tuple[dict[str, Any], np.ndarray]]:
        """(row, frame) of every frame with t_start_ns <= t_ns < t_end_ns, in time order."""
        lo, hi = np.searchsorted(self.t_ns, [t_start_ns, t_end_ns])
        for i in range(int(lo), int(hi)):
            yield self.row(i), self.frame(i)
