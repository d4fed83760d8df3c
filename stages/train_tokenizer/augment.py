"""Training-time augmentation of IMU windows (the `tiny` preset's `augment`; the paper names none).

Why: a tiny preset trains on the few windows of one short sequence (mini: 11 training windows, 5.6 s of driving),
and its held-out windows hold manoeuvres the training split lacks (a turn the other way, a harder brake). Without
augmentation the IMU tokenizer learns those 11 windows (training L1 0.23-0.27, held-out 0.55-0.61 on mini seeds
0, 5, 11 at 300 steps); with it the held-out L1 drops to 0.46-0.47, 0.57-0.59 of the mean window's, on all three.

What, per window of a batch (input = target, so any transform of a plausible window is a window to reconstruct):
- each channel's sign flipped with probability 1/2 (mirrored motion: a left turn for a right one);
- the window reversed in time with probability 1/2;
- each channel scaled by exp(u), u uniform in [-0.7, 0.7] (gentler or harsher driving, about 0.5x to 2x).

The draws come from a generator seeded by (seed, step, rank), so a resumed run repeats the same batches.
"""

from __future__ import annotations

import torch

LOG_SCALE_RANGE = 0.7  # channel gains exp(u), u ~ U[-0.7, 0.7]


def step_generator(seed: int, step: int, rank: int) -> torch.Generator:
    """The CPU generator of one training step's augmentation draws."""
    return torch.Generator().manual_seed((seed * 1_000_003 + step) * 64 + rank)


def augment_imu(x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """x (B, C, T) float32 model-ready IMU windows -> (B, C, T) augmented (module docstring), on x's device."""
    b, c, _ = x.shape
    sign = torch.where(torch.rand(b, c, 1, generator=generator) < 0.5, -1.0, 1.0)
    reverse = torch.rand(b, generator=generator) < 0.5
    gain = torch.exp(torch.empty(b, c, 1).uniform_(-LOG_SCALE_RANGE, LOG_SCALE_RANGE, generator=generator))
    x = torch.where(reverse.to(x.device)[:, None, None], x.flip(-1), x)
    return x * (sign * gain).to(x.device, x.dtype)
