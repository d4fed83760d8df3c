"""Scoring a trained tokenizer on held-out frames against the two trivial baselines the issue names.

Each predictor is scored with the modality's own training loss (`models.losses.reconstruction_loss`: its total
and parts), on the same frames:

- `model`: the tokenizer's reconstruction (EMA weights) of every held-out frame;
- `mean_frame`: the per-pixel mean of the training frames (LiDAR: mean log range over the valid returns of each
  pixel and the logit of its validity rate; IMU: the mean training window);
- `zero_frame` (events only): no activity anywhere, the trivial answer to sparse filter-bank frames under the
  balanced loss; it scores below the mean frame there, so the mean frame alone would pass a model that outputs
  nothing (`loss_over_zero_frame`);
- `previous_frame`: the same window's frame one slot (0.2 s) earlier, scored on the frames that have one, with
  the model scored again on exactly those (`model_on_previous`); IMU: each 40-sample chunk predicted by the one
  before it, scored on chunks 2..16 for both.

Codebook usage (`models.fsq.codebook_usage`) is over the tokens of every held-out frame.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from models.fsq import codebook_usage
from models.losses import reconstruction_loss
from models.presets import TokenizerConfig
from stages.train_tokenizer.trainer import fit_input
from stages.windows.api import FrameDataset

VALID_LOGIT = 6.0  # a 0/1 validity as a logit (sigmoid(6) = 0.9975)


def mean_frame(train: FrameDataset, config: TokenizerConfig) -> torch.Tensor:
    """(1, C, H, W) the mean-frame predictor in the model's output space, from the training frames."""
    total, valid_sum, count = None, None, 0
    for i in range(len(train)):
        x = fit_input(train[i][0][None], config).double()
        if config.modality == "lidar":
            valid = x[:, 1:2]
            total = x[:, :1] * valid if total is None else total + x[:, :1] * valid
            valid_sum = valid if valid_sum is None else valid_sum + valid
        else:
            total = x if total is None else total + x
        count += 1
    assert total is not None and count > 0
    if config.modality != "lidar":
        return (total / count).float()
    assert valid_sum is not None
    log_range = total / valid_sum.clamp(min=1)
    rate = (valid_sum / count).clamp(1e-3, 1 - 1e-3)
    return torch.cat([log_range, torch.log(rate / (1 - rate))], dim=1).float()


def _as_prediction(x: torch.Tensor, config: TokenizerConfig) -> torch.Tensor:
    """A stored input used as a prediction: LiDAR validity 0/1 becomes a confident logit."""
    if config.modality != "lidar":
        return x
    return torch.cat([x[:, :1], (2 * x[:, 1:2] - 1) * VALID_LOGIT], dim=1)


class _Mean:
    """Running item-weighted means of loss parts."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.n = 0

    def add(self, parts: dict[str, float], total: float, n: int) -> None:
        for k, v in {**parts, "loss": total}.items():
            self.sums[k] = self.sums.get(k, 0.0) + v * n
        self.n += n

    def result(self) -> dict[str, float]:
        return {k: v / self.n for k, v in self.sums.items()} if self.n else {}


def _score(into: _Mean, config: TokenizerConfig, pred: torch.Tensor, target: torch.Tensor) -> None:
    total, parts = reconstruction_loss(config.modality, pred, target)
    into.add(parts, float(total), int(target.shape[0]))


@torch.no_grad()
def evaluate(model: nn.Module, config: TokenizerConfig, held_out: FrameDataset, train: FrameDataset,
             device: torch.device, batch_size: int) -> dict[str, Any]:
    """Held-out scores of the model and the baselines, codebook usage, and counts (module docstring)."""
    model.eval()
    mean = mean_frame(train, config).to(device)
    scores = {k: _Mean() for k in ("model", "mean_frame", "zero_frame", "previous_frame", "model_on_previous")}
    indices: list[torch.Tensor] = []
    chunk = config.patch[1]
    for start in range(0, len(held_out), batch_size):
        items = range(start, min(start + batch_size, len(held_out)))
        x = fit_input(torch.stack([held_out[i][0] for i in items]).to(device), config)
        pred, _, idx = model(x)
        indices.append(idx.reshape(-1).cpu())
        _score(scores["model"], config, pred, x)
        _score(scores["mean_frame"], config, mean.expand_as(x), x)
        if config.modality == "events":
            _score(scores["zero_frame"], config, torch.zeros_like(x), x)
        if config.modality == "imu":
            _score(scores["previous_frame"], config, x[..., :-chunk], x[..., chunk:])
            _score(scores["model_on_previous"], config, pred[..., chunk:], x[..., chunk:])
            continue
        prev = [(j, held_out.previous(i)) for j, i in enumerate(items)]
        have = [(j, p) for j, p in prev if p is not None]
        if have:
            rows = torch.tensor([j for j, _ in have])
            p = _as_prediction(fit_input(torch.stack([q for _, q in have]).to(device), config), config)
            _score(scores["previous_frame"], config, p, x[rows])
            _score(scores["model_on_previous"], config, pred[rows], x[rows])
    codebook = config.codebook_size
    usage = codebook_usage(torch.cat(indices), codebook) if indices else {}
    result: dict[str, Any] = {k: v.result() for k, v in scores.items()}
    result.update(frames=len(held_out), previous_frames=scores["previous_frame"].n, codebook=usage,
                  codebook_size=codebook)
    m, b = result["model"].get("loss"), result["mean_frame"].get("loss")
    result["loss_over_mean_frame"] = m / b if m is not None and b else None
    z = result["zero_frame"].get("loss")
    result["loss_over_zero_frame"] = m / z if m is not None and z else None
    mp, bp = result["model_on_previous"].get("loss"), result["previous_frame"].get("loss")
    result["loss_over_previous_frame"] = mp / bp if mp is not None and bp else None
    return result
