"""Read API of the windows output: the module training and probes import (torch datasets over the shards).

    table = windows_table("data/mini/windows")              # one row per window (layout.WINDOWS_SCHEMA)
    ds = WindowDataset(["data/mini/windows"], "train")       # item: every array of one window + provenance
    fr = FrameDataset(["data/mini/windows"], "train", "rgb") # item: one model-ready frame + provenance
    loader = torch.utils.data.DataLoader(fr, batch_size=8, shuffle=True, num_workers=2)

Arrays are memory-mapped .npy files (one per shard and array), opened lazily in each worker process: an item
reads only its own window's bytes, so memory stays bounded whatever the number of sequences and workers.

Model inputs (`model_input`): RGB uint8 -> float32 in [-1, 1]; events the filter-bank values as float32; LiDAR
range (H, Wc) -> 2 channels (log range in m, 0 where there is no return; validity 0/1); IMU (T, 6) -> (6, T)
standardised with the training split's per-channel mean and standard deviation (`imu_statistics`).
`FrameDataset` gives each distinct frame of a split once: windows overlap (training windows share 5 of their
8 frames), so frames are keyed by (sequence, slot time) and repeats are dropped; IMU items are whole windows.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import torch
from torch.utils.data import Dataset

from pipeline.errors import OctoError
from pipeline.shards import ShardSet, open_shards
from stages.windows.layout import ARRAYS, GEOMETRY_STREAM, SAMPLES_STREAM, STAGE_NAME, WINDOWS_TABLE, shard_dir

__all__ = ["FRAME_ARRAY", "FrameDataset", "Modality", "WindowDataset", "geometry", "imu_statistics", "model_input",
           "open_windows", "windows_table"]

Windows = str | Path | ShardSet
Modality = Literal["rgb", "events", "lidar", "imu"]
FRAME_ARRAY: dict[str, str] = {"rgb": "rgb", "events": "events", "lidar": "lidar_range_m", "imu": "imu"}


def open_windows(windows: Windows) -> ShardSet:
    """The windows output at `windows`, validated (ShardError when incomplete or another stage's)."""
    return windows if isinstance(windows, ShardSet) else open_shards(windows, stage=STAGE_NAME)


def windows_table(windows: Windows) -> pa.Table:
    """One row per window (`layout.WINDOWS_SCHEMA`), in time order."""
    return open_windows(windows).read_table(WINDOWS_TABLE)


def geometry(windows: Windows) -> dict[str, np.ndarray]:
    """`K_rgb`, `K_events` (3, 3) of the square images, `lidar_columns`, `pixel_shift_by_row`."""
    return open_windows(windows).npz(GEOMETRY_STREAM, GEOMETRY_STREAM)


class _Arrays:
    """Memory-mapped arrays of the windows outputs, opened on first use in the current process."""

    def __init__(self, outputs: list[ShardSet]) -> None:
        self.outputs = outputs
        self._maps: dict[tuple[int, int, str], np.ndarray] = {}

    def window(self, output: int, shard: int, index: int, name: str) -> np.ndarray:
        key = (output, shard, name)
        if key not in self._maps:
            path = self.outputs[output].file(SAMPLES_STREAM, f"{shard_dir(shard)}/{name}.npy")
            self._maps[key] = np.load(path, mmap_mode="r")
        return np.array(self._maps[key][index])  # a copy: the map is read-only

    def __getstate__(self) -> dict[str, Any]:
        return {"outputs": self.outputs, "_maps": {}}  # workers open their own maps


def _rows(outputs: list[ShardSet], splits: Sequence[str]) -> list[dict[str, Any]]:
    rows = []
    for o, shards in enumerate(outputs):
        table = windows_table(shards).to_pylist()
        rows += [dict(r, output=o) for r in table if r["split"] in splits]
    return rows


def _open_all(windows: Sequence[Windows]) -> list[ShardSet]:
    if not windows:
        raise OctoError("no windows outputs given (run `octo windows` on a sequence first)")
    return [open_windows(w) for w in windows]


def model_input(modality: Modality, array: np.ndarray, imu_mean: np.ndarray | None = None,
                imu_std: np.ndarray | None = None) -> torch.Tensor:
    """One stored frame (or IMU window) -> the tokenizer's float32 input (module docstring)."""
    if modality == "rgb":
        return torch.from_numpy(array.astype(np.float32) / 127.5 - 1.0)
    if modality == "events":
        return torch.from_numpy(array.astype(np.float32))
    if modality == "lidar":
        valid = array > 0
        log_range = np.where(valid, np.log(np.where(valid, array, 1.0)), 0.0)
        return torch.from_numpy(np.stack([log_range, valid]).astype(np.float32))
    if imu_mean is None or imu_std is None:
        raise ValueError("IMU inputs need the training split's imu_mean and imu_std (imu_statistics)")
    return torch.from_numpy(((array - imu_mean) / imu_std).T.astype(np.float32).copy())


def imu_statistics(windows: Sequence[Windows], split: str = "train") -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and standard deviation (6,) float64 of the IMU windows of `split` (std floored at 1e-6)."""
    ds = WindowDataset(windows, split, arrays=("imu",))
    if len(ds) == 0:
        raise OctoError(f"no {split} windows in {[str(o.directory) for o in ds.arrays.outputs]}")
    imu = np.concatenate([ds[i]["imu"].numpy() for i in range(len(ds))])
    return imu.mean(axis=0), np.maximum(imu.std(axis=0), 1e-6)


class WindowDataset(Dataset[dict[str, Any]]):
    """Windows of `splits` of several windows outputs: item = {array name: tensor (stored dtype, no window axis)}
    for each of `arrays` (default: all of `layout.ARRAYS`) plus provenance (`sequence`, `window`, `split`,
    `t_start_ns`, `t_end_ns`)."""

    def __init__(self, windows: Sequence[Windows], splits: str | Sequence[str],
                 arrays: Sequence[str] = tuple(ARRAYS)) -> None:
        unknown = sorted(set(arrays) - set(ARRAYS))
        if unknown:
            raise ValueError(f"unknown window arrays {unknown}; known: {sorted(ARRAYS)}")
        outputs = _open_all(windows)
        self.arrays = _Arrays(outputs)
        self.names = tuple(arrays)
        self.rows = _rows(outputs, [splits] if isinstance(splits, str) else list(splits))

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, Any]:
        r = self.rows[i]
        item: dict[str, Any] = {n: torch.from_numpy(self.arrays.window(r["output"], r["shard"], r["index"], n))
                                for n in self.names}
        item.update(sequence=r["sequence"], window=r["window"], split=r["split"], t_start_ns=r["t_start_ns"],
                    t_end_ns=r["t_end_ns"])
        return item


class FrameDataset(Dataset[tuple[torch.Tensor, dict[str, Any]]]):
    """Distinct frames of one modality in `splits` (module docstring): item = (model input, provenance with
    `sequence`, `window`, `slot` (-1 for IMU), `t_ns` (slot time; IMU: the first grid time))."""

    def __init__(self, windows: Sequence[Windows], splits: str | Sequence[str], modality: Modality,
                 imu_stats: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        if modality not in FRAME_ARRAY:
            raise ValueError(f"unknown modality {modality!r}; known: {sorted(FRAME_ARRAY)}")
        outputs = _open_all(windows)
        self.arrays = _Arrays(outputs)
        self.modality: Modality = modality
        self.imu_stats = imu_stats
        if modality == "imu" and imu_stats is None:
            raise ValueError("FrameDataset('imu') needs imu_stats (imu_statistics on the training split)")
        seen: set[tuple[str, int]] = set()
        self.items: list[tuple[int, int, int, int, str, int]] = []  # output, shard, index, slot, sequence, window
        self.times: list[int] = []
        for r in _rows(outputs, [splits] if isinstance(splits, str) else list(splits)):
            slots = [(-1, r["imu_t0_ns"])] if modality == "imu" else list(enumerate(r["slot_t_ns"]))
            for slot, t_ns in slots:
                if (r["sequence"], t_ns) in seen:
                    continue
                seen.add((r["sequence"], t_ns))
                self.items.append((r["output"], r["shard"], r["index"], slot, r["sequence"], r["window"]))
                self.times.append(int(t_ns))

    def __len__(self) -> int:
        return len(self.items)

    def previous(self, i: int) -> torch.Tensor | None:
        """The model input of item i's window one slot earlier (0.2 s before), None for slot 0 and for IMU."""
        output, shard, index, slot, _, _ = self.items[i]
        if slot <= 0:
            return None
        stored = self.arrays.window(output, shard, index, FRAME_ARRAY[self.modality])
        return model_input(self.modality, stored[slot - 1])

    def __getitem__(self, i: int) -> tuple[torch.Tensor, dict[str, Any]]:
        output, shard, index, slot, sequence, window = self.items[i]
        stored = self.arrays.window(output, shard, index, FRAME_ARRAY[self.modality])
        array = stored if slot < 0 else stored[slot]
        mean, std = self.imu_stats if self.imu_stats is not None else (None, None)
        x = model_input(self.modality, array, mean, std)
        return x, {"sequence": sequence, "window": window, "slot": slot, "t_ns": self.times[i]}
