"""Read API of the tokenizer training output (`data/tokenizers/<modality>/`): the frozen tokenizer other stages
apply (the token targets of the MAE).

    tok = load_tokenizer("data/tokenizers/rgb")   # EMA weights, eval mode, on the CPU
    codes, indices = tok.encode_frames(frames)     # stored window frames -> FSQ values and code indices

A `FrozenTokenizer` turns the arrays the windows stage stores (one window's frames of one modality, or its IMU
window) into the tokenizer's input exactly as its training did (`stages.windows.api.model_input` with the
checkpoint's input statistics, then `fit_input` to the preset's size), and encodes them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.presets import TokenizerConfig, build_tokenizer
from pipeline.errors import OctoError
from pipeline.shards import open_shards, sha256_file
from stages.train_tokenizer.trainer import fit_input
from stages.windows.api import model_input

__all__ = ["FrozenTokenizer", "fit_input", "load_tokenizer"]

CHECKPOINT = ("model", "tokenizer.pt")


@dataclass
class FrozenTokenizer:
    """A trained tokenizer with its preset and input statistics; `sha256` is its checkpoint file's hash."""

    model: torch.nn.Module
    config: TokenizerConfig
    stats: tuple[np.ndarray, np.ndarray] | None
    sha256: str

    @torch.no_grad()
    def encode_frames(self, stored: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stored arrays of one modality -> (codes float32 in [-1, 1], indices int32).

        Frames (F, ...) as the windows stage stores one window's frames -> codes (F, gh * gw, 5), indices
        (F, gh * gw), tokens row-major over the grid; IMU (T, 6) one window -> codes (n_chunks, 5), indices
        (n_chunks,)."""
        modality = self.config.modality
        frames = [stored] if modality == "imu" else list(stored)
        codes, indices = [], []
        for frame in frames:  # one at a time: a frame's tokens do not depend on what it is batched with
            x = fit_input(model_input(modality, frame, self.stats)[None], self.config)  # type: ignore[arg-type]
            c, i = self.model.encode(x)  # type: ignore[operator]
            codes.append(c.reshape(-1, c.shape[-1]))
            indices.append(i.reshape(-1))
        if modality == "imu":
            return codes[0].numpy().astype(np.float32), indices[0].numpy().astype(np.int32)
        return torch.stack(codes).numpy().astype(np.float32), torch.stack(indices).numpy().astype(np.int32)


def load_tokenizer(directory: str | Path) -> FrozenTokenizer:
    """The tokenizer a train_tokenizer output holds (an OctoError naming the directory and the fix otherwise)."""
    directory = Path(directory)
    shards = open_shards(directory, stage="train_tokenizer")
    path = shards.file(*CHECKPOINT)
    checkpoint: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=False)
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in checkpoint["config"].items()}
    config = TokenizerConfig(**fields)  # type: ignore[arg-type]
    model = build_tokenizer(config)
    try:
        model.load_state_dict(checkpoint["state_dict"])
    except RuntimeError as err:
        raise OctoError(f"{path}: the weights do not fit the stored config ({err}); retrain with "
                        "`octo train-tokenizer`") from None
    model.eval()
    stats = None if checkpoint["input_mean"] is None else (np.asarray(checkpoint["input_mean"]),
                                                            np.asarray(checkpoint["input_std"]))
    return FrozenTokenizer(model, config, stats, sha256_file(path))
