"""Read API of the windows output: the module training and probes import (torch datasets over the shards).

    table = windows_table("data/mini/windows")              # one row per window (layout.WINDOWS_SCHEMA)
    ds = WindowDataset(["data/mini/windows"], "train")       # item: every array of one window + provenance
    fr = FrameDataset(["data/mini/windows"], "train", "rgb") # item: one model-ready frame + provenance
    loader = torch.utils.data.DataLoader(fr, batch_size=8, shuffle=True, num_workers=2)

Arrays are memory-mapped .npy files (one per shard and array), opened lazily in each worker process: an item
reads only its own window's bytes, so memory stays bounded whatever the number of sequences and workers.

Model inputs (`model_input`): RGB uint8 -> float32 in [-1, 1]; events the filter-bank values divided by the
training split's per-channel RMS (no offset: 0 stays "no activity"; the bank's values are sparse and about 0.05
RMS, so unscaled they would reach the tokenizer 10x weaker than the other modalities); LiDAR range (H, Wc) -> 2
channels (log range in m, 0 where there is no return; validity 0/1); IMU (T, 6) -> (6, T) with each window's own
per-channel mean removed, then divided by a fixed per-channel scale: the RMS of the mean-removed training windows.
That is the paper's "we regress upon the time series after removing the mean and applying a fixed normalization
to the dataset" (section 3.2), read as the window's mean (our assumption: the text does not say which mean). So the
IMU tokens carry a window's dynamics, not its offset (gravity, biases, a steady turn rate): with a dataset-wide
mean instead, a held-out turn faster than any in the training split lies outside what the tokenizer learned to
reconstruct (mini seed 0: held-out gyro z 9.6 standard deviations off the training mean). `input_statistics`
computes both scalings.
`FrameDataset` gives each distinct frame of a split once: windows overlap (training windows share 5 of their
8 frames), so frames are keyed by (sequence, slot time) and repeats are dropped; IMU items are whole windows.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import pyarrow as pa
import torch
from torch.utils.data import Dataset

from pipeline.errors import OctoError
from pipeline.shards import ShardSet, open_shards
from pipeline.stage_contract import StageInputs
from stages.windows.layout import ARRAYS, GEOMETRY_STREAM, SAMPLES_STREAM, STAGE_NAME, WINDOWS_TABLE, shard_dir
from stages.windows.params import WindowsParams

if TYPE_CHECKING:
    from stages.windows.steps import StepReader

__all__ = ["FRAME_ARRAY", "FrameDataset", "Modality", "WindowDataset", "WindowsParams", "geometry", "input_statistics",
           "model_input", "open_windows", "shard_dir", "step_reader", "windows_table"]

Windows = str | Path | ShardSet
Modality = Literal["rgb", "events", "lidar", "imu"]
FRAME_ARRAY: dict[str, str] = {"rgb": "rgb", "events": "events", "lidar": "lidar_range_m", "imu": "imu"}


def open_windows(windows: Windows) -> ShardSet:
    """The windows output at `windows`, validated (ShardError when incomplete or another stage's)."""
    return windows if isinstance(windows, ShardSet) else open_shards(windows, stage=STAGE_NAME)


def windows_table(windows: Windows) -> pa.Table:
    """One row per window (`layout.WINDOWS_SCHEMA`), in time order."""
    return open_windows(windows).read_table(WINDOWS_TABLE)


def step_reader(params: WindowsParams, inputs: StageInputs) -> StepReader:
    """A sequence's stage outputs as a stream of 0.2 s steps under windows params `params` (`stages.windows.steps`;
    inputs as the windows stage's, ground_truth not needed). Imported on call: it opens the video and the scans."""
    from stages.windows.steps import StepReader

    return StepReader(params, inputs)


def geometry(windows: Windows) -> dict[str, np.ndarray]:
    """`K_rgb`, `K_events` (3, 3) of the square images, `lidar_columns`, `pixel_shift_by_row`."""
    return open_windows(windows).npz(GEOMETRY_STREAM, GEOMETRY_STREAM)


class _Arrays:
    """Memory-mapped arrays of the windows outputs, opened on first use in the current process."""

    def __init__(self, outputs: list[ShardSet]) -> None:
        self.outputs = outputs
        self._maps: dict[tuple[int, int, str], np.ndarray] = {}

    def window(self, output: int, shard: int, index: int, name: str, slot: int | None = None) -> np.ndarray:
        """Array `name` of one window (or of one slot of it: only those bytes are read)."""
        key = (output, shard, name)
        if key not in self._maps:
            path = self.outputs[output].file(SAMPLES_STREAM, f"{shard_dir(shard)}/{name}.npy")
            self._maps[key] = np.load(path, mmap_mode="r")
        view = self._maps[key][index] if slot is None else self._maps[key][index, slot]
        return np.array(view)  # a copy: the map is read-only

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


Stats = tuple[np.ndarray, np.ndarray]
SCALED: tuple[Modality, ...] = ("events", "imu")


def model_input(modality: Modality, array: np.ndarray, stats: Stats | None = None) -> torch.Tensor:
    """One stored frame (or IMU window) -> the tokenizer's float32 input (module docstring); `stats` (mean, std)
    per channel, from `input_statistics`, for events and IMU."""
    if modality == "rgb":
        return torch.from_numpy(array.astype(np.float32) / 127.5 - 1.0)
    if modality in SCALED and stats is None:
        raise ValueError(f"{modality} inputs need the training split's statistics (input_statistics)")
    if modality == "events":
        assert stats is not None
        return torch.from_numpy(array.astype(np.float32) / stats[1].astype(np.float32)[:, None, None])
    if modality == "lidar":
        valid = array > 0
        log_range = np.where(valid, np.log(np.where(valid, array, 1.0)), 0.0)
        return torch.from_numpy(np.stack([log_range, valid]).astype(np.float32))
    assert stats is not None
    return torch.from_numpy(((_mean_removed(array) - stats[0]) / stats[1]).T.astype(np.float32).copy())


def _mean_removed(imu: np.ndarray) -> np.ndarray:
    """(T, 6) IMU window -> (T, 6) float64 minus its own per-channel mean."""
    imu = imu.astype(np.float64)
    return imu - imu.mean(axis=0)


def input_statistics(windows: Sequence[Windows], modality: Modality, split: str = "train") -> Stats | None:
    """The (mean, std) per channel a modality's inputs are scaled with, from the windows of `split`: IMU zero and
    the RMS (6,) over every sample of the windows with each window's own mean removed; events zero and the RMS (C,)
    over every pixel of the distinct frames; None for RGB and LiDAR (fixed scalings). Each std is floored at 1e-6."""
    if modality not in SCALED:
        return None
    ds = WindowDataset(windows, split, arrays=(FRAME_ARRAY[modality],))
    if len(ds) == 0:
        raise OctoError(f"no {split} windows in {[str(o.directory) for o in ds.arrays.outputs]}")
    if modality == "imu":
        imu = np.concatenate([_mean_removed(ds[i]["imu"].numpy()) for i in range(len(ds))])
        return np.zeros(imu.shape[1]), np.maximum(np.sqrt((imu ** 2).mean(axis=0)), 1e-6)
    sq, n, seen = None, 0, set()
    for i in range(len(ds)):
        row = ds.rows[i]
        for slot, t_ns in enumerate(row["slot_t_ns"]):
            if (row["sequence"], t_ns) in seen:
                continue
            seen.add((row["sequence"], t_ns))
            frame = ds[i]["events"][slot].numpy().astype(np.float64)
            sq = (frame ** 2).sum(axis=(1, 2)) if sq is None else sq + (frame ** 2).sum(axis=(1, 2))
            n += frame.shape[1] * frame.shape[2]
    assert sq is not None
    rms = np.maximum(np.sqrt(sq / n), 1e-6)
    return np.zeros_like(rms), rms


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
                 stats: Stats | None = None) -> None:
        if modality not in FRAME_ARRAY:
            raise ValueError(f"unknown modality {modality!r}; known: {sorted(FRAME_ARRAY)}")
        outputs = _open_all(windows)
        self.arrays = _Arrays(outputs)
        self.modality: Modality = modality
        self.stats = stats
        if modality in SCALED and stats is None:
            raise ValueError(f"FrameDataset({modality!r}) needs stats (input_statistics on the training split)")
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
        stored = self.arrays.window(output, shard, index, FRAME_ARRAY[self.modality], slot - 1)
        return model_input(self.modality, stored, self.stats)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, dict[str, Any]]:
        output, shard, index, slot, sequence, window = self.items[i]
        array = self.arrays.window(output, shard, index, FRAME_ARRAY[self.modality], None if slot < 0 else slot)
        x = model_input(self.modality, array, self.stats)
        return x, {"sequence": sequence, "window": window, "slot": slot, "t_ns": self.times[i]}
