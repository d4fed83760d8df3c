"""Structured synthetic batches for the tokenizer tests and the overfit-one-batch loop they share."""

import math

import torch
from torch import Tensor, nn
from torch.nn.functional import interpolate

from models.losses import reconstruction_loss
from models.optim import build_optimizers
from models.presets import Modality


def smooth_field(b: int, c: int, h: int, w: int, cells: int, g: torch.Generator) -> Tensor:
    """(b, c, h, w) float32: bicubic upsampling of a cells x cells grid of N(0, 1) values."""
    return interpolate(torch.randn(b, c, cells, cells, generator=g), size=(h, w), mode="bicubic", align_corners=False)


def structured_batch(modality: Modality, shape: tuple[int, ...], g: torch.Generator) -> Tensor:
    """A batch (shape[0] samples) in the tokenizer's input convention (see models.losses)."""
    b = shape[0]
    if modality == "rgb":  # smooth colour images in [-1, 1]
        return torch.tanh(smooth_field(b, 3, shape[2], shape[3], 4, g))
    if modality == "events":  # sparse blobs of activity decaying over the three filter-bank channels
        field = smooth_field(b, 1, shape[2], shape[3], 6, g)
        active = (field.abs() > 1.2).float()
        return torch.cat([field * active * decay for decay in (1.0, 0.6, 0.3)], dim=1)
    if modality == "lidar":  # smooth log-range below a wavy horizon (sky above is invalid)
        h, w = shape[2], shape[3]
        log_range = math.log(20.0) + 0.5 * smooth_field(b, 1, h, w, 4, g)
        horizon = h * (0.15 + 0.15 * torch.rand(b, 1, 1, 1, generator=g)) + 0.06 * h * smooth_field(b, 1, 1, w, 4, g)
        valid = (torch.arange(h).view(1, 1, h, 1) > horizon).float()
        return torch.cat([log_range * valid, valid], dim=1)
    t = torch.arange(shape[2]) / 400.0  # IMU: two sinusoids per channel at random frequencies and phases
    freq = 0.5 + 3 * torch.rand(b, shape[1], 1, generator=g)
    phase = 2 * math.pi * torch.rand(b, shape[1], 1, generator=g)
    return torch.sin(2 * math.pi * freq * t + phase) + 0.5 * torch.sin(2 * math.pi * 2.3 * freq * t)


def overfit(
    model: nn.Module, modality: Modality, x: Tensor, steps: int, input_weight: str, lr: float = 6e-3
) -> list[dict[str, float]]:
    """Train `model` on the fixed batch x (its own target) with the project's optimizers; the loss parts per step.

    After the first backward pass every parameter must have a finite gradient, and the input layer's weight (the
    parameter named `input_weight`) a non-zero one:
    a decoder can memorise a batch from the codes of a frozen random encoder, so the loss alone would not show a
    broken straight-through estimator.
    """
    optimizers, schedulers = build_optimizers(model, lr=lr, weight_decay=0.0, total_steps=steps)
    history = []
    for step in range(steps):
        recon, _, _ = model(x)
        loss, parts = reconstruction_loss(modality, recon, x)
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        loss.backward()
        if step == 0:
            for name, p in model.named_parameters():
                assert p.grad is not None and torch.isfinite(p.grad).all(), name
            grad = model.get_parameter(input_weight).grad
            assert grad is not None and grad.abs().sum() > 0, f"no gradient reaches {input_weight}"
        nn.utils.clip_grad_norm_(model.parameters(), 0.5)
        for opt in optimizers:
            opt.step()
        for sched in schedulers:
            sched.step()
        history.append(parts | {"total": float(loss.detach())})
    return history
