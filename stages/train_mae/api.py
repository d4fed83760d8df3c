"""Read API of the MAE pretraining output (`data/mae/<variant>/`): the trained model and what its inputs need.

    mae = load_mae("data/mae/late")        # or the checkpoint file data/mae/late/model/mae.pt
    mae.model                              # MaskedAutoencoder, EMA weights, eval mode, on the CPU
    x = mae.frame_input("rgb", frame)      # one stored frame -> (1, C, H, W) model input, as training made it
    imu = mae.imu_input(imu_window)        # one stored IMU window (T, 6) -> (1, 6, T)

The architecture is rebuilt from the checkpoint's variant and preset (`models.mae_presets`) and must equal the
stored config: a checkpoint from other code is refused, naming the fix, rather than loaded into another model.
"""

from __future__ import annotations

import pickle
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.mae import MAEConfig, MaskedAutoencoder
from models.mae_presets import mae_preset
from models.presets import Modality, TokenizerConfig
from models.presets import preset as tokenizer_preset
from pipeline.errors import OctoError
from pipeline.shards import open_shards, sha256_file
from stages.train_mae.params import VARIANTS
from stages.train_tokenizer.api import fit_input
from stages.windows.api import Stats, model_input

__all__ = ["TrainedMae", "load_mae"]

CHECKPOINT = ("model", "mae.pt")


@dataclass
class TrainedMae:
    """A trained MAE with its variant, preset, the training windows' input statistics and the checkpoint's hash."""

    model: MaskedAutoencoder
    config: MAEConfig
    variant: str
    preset: str
    stats: dict[Modality, Stats | None]
    sha256: str
    path: Path

    @cached_property
    def tokenizer_configs(self) -> dict[Modality, TokenizerConfig]:
        """The tokenizer preset of each modality (the input sizes `fit_input` resizes to)."""
        return {s.name: tokenizer_preset(s.name, self.preset) for s in self.config.modalities}  # type: ignore[arg-type]

    def frame_input(self, modality: Modality, frame: np.ndarray) -> torch.Tensor:
        """One stored frame (as the windows stage stores a slot) -> (1, C, H, W) float32 model input."""
        x = model_input(modality, frame, self.stats[modality])[None]
        return fit_input(x, self.tokenizer_configs[modality])

    def imu_input(self, imu: np.ndarray) -> torch.Tensor:
        """One stored IMU window (T, 6) -> (1, 6, T) float32 (the window's own mean removed, training's scale)."""
        return model_input("imu", imu, self.stats["imu"])[None]


def _checkpoint_file(path: Path) -> Path:
    if path.is_file():
        return path
    return open_shards(path, stage="train_mae").file(*CHECKPOINT)


def load_mae(path: str | Path) -> TrainedMae:
    """The MAE a train_mae output directory (or its `model/mae.pt`) holds; an OctoError naming the file and the
    fix when it is not one, or does not fit this code's architecture."""
    file = _checkpoint_file(Path(path))
    try:
        checkpoint: dict[str, Any] = torch.load(file, map_location="cpu", weights_only=False)
        variant, preset, stored = checkpoint["variant"], checkpoint["preset"], checkpoint["config"]
        stats_lists = checkpoint["input_stats"]
    except (OSError, RuntimeError, KeyError, EOFError, TypeError, pickle.UnpicklingError) as err:
        raise OctoError(f"{file}: not a train_mae checkpoint ({err.__class__.__name__}: {err}); give a "
                        "`octo train-mae` output (data/mae/<variant>) or its model/mae.pt") from None
    if variant not in VARIANTS:
        raise OctoError(f"{file}: unknown MAE variant {variant!r}; known: {list(VARIANTS)}")
    enc = stored["encoder"]
    config = mae_preset(VARIANTS[variant], preset, cross_depth=enc["cross_depth"],  # type: ignore[arg-type]
                        full_attention=enc["full_attention"], frames=stored["modalities"][0]["frames"])
    if _jsonable(asdict(config)) != _jsonable(stored):
        raise OctoError(f"{file}: its architecture ({stored['name']}) differs from what this code builds for "
                        f"variant {variant!r} at preset {preset!r}; retrain it with `octo train-mae` (or `dvc repro`)")
    model = MaskedAutoencoder(config)
    try:
        model.load_state_dict(checkpoint["state_dict"])
    except RuntimeError as err:
        raise OctoError(f"{file}: the weights do not fit the stored config ({err}); retrain with "
                        "`octo train-mae`") from None
    model.eval()
    stats: dict[Modality, Stats | None] = {
        m: None if s is None else (np.asarray(s[0]), np.asarray(s[1])) for m, s in stats_lists.items()}
    return TrainedMae(model, config, variant, preset, stats, sha256_file(file), file)


def _jsonable(value: Any) -> Any:
    """Tuples as lists, recursively (a stored config went through `dataclasses.asdict` and torch.save)."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value
