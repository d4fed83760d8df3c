"""The MAE's training items: one window's model inputs per modality beside its frozen token targets.

    data = MaeWindows(windows_dirs, tokens_dirs, ["train"], specs, stats, "tiny")
    item = data[i]  # {"inputs": {m: tensor}, "targets": {m: (N_m, 5) float32}}

Inputs are built as the tokenizers' were (`stages.windows.api.model_input` per frame, with the training split's
statistics for events and IMU, then `fit_input` to the preset's size): frames (T, C, H, W), IMU (6, samples).
Targets are the tokens stage's FSQ values in the MAE's token order (time-major, then row-major over the grid;
`models.modalities`). The RGB-only image MAE (T = 1) takes each distinct frame of the windows as one item.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from models.modalities import ModalitySpec
from models.presets import Modality, PresetName
from models.presets import preset as tokenizer_preset
from pipeline.errors import OctoError
from pipeline.shards import input_hash
from stages.tokens.api import TokenArrays, open_tokens
from stages.train_tokenizer.api import fit_input
from stages.windows.api import FRAME_ARRAY, Stats, WindowDataset, model_input

Item = dict[str, dict[Modality, torch.Tensor]]


def check_tokens_match(windows_dir: Path, tokens_dir: Path) -> None:
    """An OctoError when `tokens_dir` was not made from `windows_dir` as it is now (rerun `octo tokens`)."""
    made_from = open_tokens(tokens_dir).manifest.get("inputs", {}).get("windows")
    if made_from != input_hash(windows_dir):
        raise OctoError(f"{tokens_dir}: its tokens were made from another windows output than {windows_dir} (the "
                        "windows changed since); rerun `octo tokens` on the sequence, or `dvc repro`")


class MaeWindows(Dataset[Item]):
    """Windows of `splits` from several sequences (`windows_dirs[i]` with its `tokens_dirs[i]`), as MAE items."""

    def __init__(self, windows_dirs: Sequence[Path], tokens_dirs: Sequence[Path], splits: Sequence[str],
                 specs: tuple[ModalitySpec, ...], stats: dict[Modality, Stats | None], preset: PresetName) -> None:
        for w, t in zip(windows_dirs, tokens_dirs, strict=True):
            check_tokens_match(w, t)
        self.specs, self.stats = specs, stats
        self.configs = {s.name: tokenizer_preset(s.name, preset) for s in specs}
        self.windows = WindowDataset(list(windows_dirs), list(splits), arrays=[FRAME_ARRAY[s.name] for s in specs])
        self.tokens = [TokenArrays(open_tokens(t)) for t in tokens_dirs]
        self.single_frames = all(s.frames == 1 and not s.is_sequence for s in specs)
        slots = range(self._slots()) if self.single_frames else [None]
        self.items = [(i, slot) for i in range(len(self.windows)) for slot in slots]

    def _slots(self) -> int:
        rows = self.windows.rows
        return len(rows[0]["slot_t_ns"]) if rows else 0

    def __len__(self) -> int:
        return len(self.items)

    def provenance(self, i: int) -> dict[str, Any]:
        """Sequence, window number, split and slot (None: the whole window) of item i."""
        w, slot = self.items[i]
        r = self.windows.rows[w]
        return {"sequence": r["sequence"], "window": r["window"], "split": r["split"], "slot": slot}

    def targets(self, i: int) -> dict[Modality, torch.Tensor]:
        """Item i's targets only (no input is read): {modality: (N_m, 5) float32}."""
        w, slot = self.items[i]
        row = self.windows.rows[w]
        out: dict[Modality, torch.Tensor] = {}
        for spec in self.specs:
            codes = self.tokens[row["output"]].get(spec.name, "codes", row["shard"], row["index"])
            if slot is not None and not spec.is_sequence:
                codes = codes[slot:slot + 1]
            out[spec.name] = torch.from_numpy(np.ascontiguousarray(codes.reshape(-1, codes.shape[-1])))
        return out

    def __getitem__(self, i: int) -> Item:
        w, slot = self.items[i]
        row = self.windows.rows[w]
        stored = self.windows[w]
        inputs: dict[Modality, torch.Tensor] = {}
        for spec in self.specs:
            m = spec.name
            array = stored[FRAME_ARRAY[m]].numpy()
            if spec.is_sequence:
                inputs[m] = model_input(m, array, self.stats[m])
            else:
                frames = array if slot is None else array[slot:slot + 1]
                x = torch.stack([model_input(m, f, self.stats[m]) for f in frames])  # type: ignore[arg-type]
                inputs[m] = fit_input(x, self.configs[m])
        targets = self.targets(i)
        for spec in self.specs:
            if targets[spec.name].shape[0] != spec.tokens:
                raise OctoError(f"tokens of {row['sequence']} {spec.name}: {tuple(targets[spec.name].shape)} do not "
                                f"fit the MAE's {spec.tokens} tokens a window; the tokenizers' preset must be the "
                                "MAE's (rerun `octo tokens`)")
        return {"inputs": inputs, "targets": targets}
