"""The tokenizer's part of a training run: inputs resized to the preset (`fit_input`), the IMU augmentation, and
the reconstruction loss; the loop itself (optimizers, EMA, bf16, DDP, resumable checkpoints) is
`models.training.train`.

Augmentation: when the config asks for it (the tiny IMU preset), `augment.augment_imu` on each training batch,
its draws seeded by (seed, step, rank).
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn
from torch.nn.functional import interpolate

from models.losses import reconstruction_loss
from models.presets import TokenizerConfig
from models.training import Run, TrainResult, rank
from models.training import train as train_loop
from stages.train_tokenizer.augment import augment_imu, step_generator
from stages.windows.api import FrameDataset

__all__ = ["Run", "TrainResult", "fit_input", "train"]


def fit_input(x: torch.Tensor, config: TokenizerConfig) -> torch.Tensor:
    """(B, C, H, W) stored frames -> the preset's input size: area-averaged down, bilinear up; LiDAR range images
    nearest (validity stays 0/1). IMU windows pass unchanged (their length must match)."""
    if config.modality == "imu" or tuple(x.shape[-2:]) == config.input_hw:
        return x
    if config.modality == "lidar":
        return interpolate(x, size=config.input_hw, mode="nearest")
    down = x.shape[-2] >= config.input_hw[0] and x.shape[-1] >= config.input_hw[1]
    return interpolate(x, size=config.input_hw, mode="area" if down else "bilinear", align_corners=None)


def train(model: nn.Module, data: FrameDataset, run: Run, device: torch.device, resume_dir: Path,
          until_step: int | None = None) -> TrainResult:
    """Train a tokenizer on `data` ((input, provenance) items) for `run.steps` steps (`models.training.train`)."""
    config: TokenizerConfig = run.config

    def step_loss(net: nn.Module, batch: Any, step: int, autocast: Callable[[], AbstractContextManager[Any]]) -> Tensor:
        x = fit_input(batch[0].to(device), config)
        if config.augment:
            x = augment_imu(x, step_generator(run.seed, step, rank()))
        with autocast():
            pred = net(x)[0]
        return reconstruction_loss(config.modality, pred.float(), x)[0]

    return train_loop(model, data, run, device, resume_dir, step_loss, until_step, label="train_tokenizer")
