"""Finite scalar quantization (Mentzer et al. 2023) with an implicit codebook, plus codebook-usage statistics.

Each of the ``len(levels)`` latent dimensions is bounded to ``L`` integer steps and rounded with a straight-through
estimator. Codes are normalised per dimension by ``L // 2``: for L=8 the values are {-1, -0.75, ..., 0.75}
(asymmetric, no +1), for L=5 they are {-1, -0.5, 0, 0.5, 1}. The bound is
``tanh(z + shift) * half_l - offset`` with ``half_l = (L - 1)(1 + eps) / 2``, ``offset = 0.5`` for even L (0 for odd)
and ``shift = atanh(offset / half_l)``, so that bound(0) = 0 and z = 0 maps to the zero code. Quantisation always
runs in float32 with autocast off: bf16 rounding of the bounded value would move codes across step boundaries.
"""

from __future__ import annotations

import math
from contextlib import nullcontext

import torch
from torch import Tensor, nn
from torch.amp import is_autocast_available

DEFAULT_LEVELS = (8, 8, 8, 8, 5)


class FSQ(nn.Module):
    """Quantise (..., len(levels)) latents to normalised codes and int64 indices in [0, prod(levels))."""

    _levels: Tensor
    _half_l: Tensor
    _offset: Tensor
    _shift: Tensor
    _half_width: Tensor
    _basis: Tensor

    def __init__(self, levels: tuple[int, ...] = DEFAULT_LEVELS, eps: float = 1e-3) -> None:
        super().__init__()
        if not levels or any(level < 3 for level in levels):
            raise ValueError(f"FSQ levels must all be >= 3 (levels of 2 need a symmetric variant), got {levels}")
        self.levels = tuple(int(level) for level in levels)
        level_t = torch.tensor(self.levels, dtype=torch.float32)
        half_l = (level_t - 1) * (1 + eps) / 2
        offset = torch.where(level_t % 2 == 0, 0.5, 0.0)
        basis = torch.cumprod(torch.tensor((1, *self.levels[:-1]), dtype=torch.int64), dim=0)
        self.register_buffer("_levels", torch.tensor(self.levels, dtype=torch.int64), persistent=False)
        self.register_buffer("_half_l", half_l, persistent=False)
        self.register_buffer("_offset", offset, persistent=False)
        self.register_buffer("_shift", torch.atanh(offset / half_l), persistent=False)
        self.register_buffer("_half_width", (level_t // 2), persistent=False)
        self.register_buffer("_basis", basis, persistent=False)

    @property
    def dim(self) -> int:
        """Latent dimensionality (number of levels)."""
        return len(self.levels)

    @property
    def codebook_size(self) -> int:
        """Number of distinct codes, prod(levels) (20480 for the default levels)."""
        return math.prod(self.levels)

    def bound(self, z: Tensor) -> Tensor:
        """Map float32 (..., dim) latents into (-L/2, L/2) per dimension; bound(0) = 0."""
        return torch.tanh(z + self._shift) * self._half_l - self._offset

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """z: (..., dim) any float dtype -> (codes (..., dim) float32 in [-1, 1], indices (...) int64)."""
        if z.shape[-1] != self.dim:
            raise ValueError(f"FSQ expects a last dimension of {self.dim}, got shape {tuple(z.shape)}")
        device_type = z.device.type
        no_autocast = (
            torch.autocast(device_type, enabled=False) if is_autocast_available(device_type) else nullcontext()
        )
        with no_autocast:  # (meta tensors have no autocast)
            bounded = self.bound(z.float())
            rounded = bounded + (torch.round(bounded) - bounded).detach()
            codes = rounded / self._half_width
        return codes, self.codes_to_indices(codes.detach())

    def check_indices(self, indices: Tensor) -> None:
        """Fail (RuntimeError) unless every index is in [0, codebook_size); asynchronous on GPUs, free on meta."""
        in_range = ((indices >= 0) & (indices < self.codebook_size)).all()
        torch._assert_async(in_range, f"FSQ indices outside [0, {self.codebook_size}): a dtype or cast bug upstream")

    def codes_to_indices(self, codes: Tensor) -> Tensor:
        """Normalised codes (..., dim) -> int64 indices (...); rounds before the integer cast."""
        level_idx = torch.round(codes.float() * self._half_width + self._half_width).to(torch.int64)
        return (level_idx * self._basis).sum(dim=-1)

    def indices_to_codes(self, indices: Tensor) -> Tensor:
        """int64 indices (...) -> normalised float32 codes (..., dim)."""
        level_idx = (indices.to(torch.int64).unsqueeze(-1) // self._basis) % self._levels
        return (level_idx.float() - self._half_width) / self._half_width


def codebook_usage(indices: Tensor, codebook_size: int) -> dict[str, float]:
    """Usage of an implicit codebook by a batch of int64 indices (any shape).

    perplexity: exp of the entropy (nats) of the code histogram, in [1, min(codebook_size, n)].
    used_share: distinct codes used / min(codebook_size, n) with n = indices.numel(). The denominator is the most
    codes n indices *can* use, so a batch that never repeats a code scores 1 whatever its size; dividing by
    codebook_size instead would make every batch smaller than 20480 tokens look like codebook collapse.
    """
    flat = indices.detach().reshape(-1).to(torch.int64)
    if flat.numel() == 0:
        raise ValueError("codebook_usage needs at least one index")
    counts = torch.bincount(flat, minlength=codebook_size).double()
    probs = counts[counts > 0] / flat.numel()
    entropy = -(probs * probs.log()).sum()
    return {
        "perplexity": float(entropy.exp()),
        "used_share": float(probs.numel()) / min(codebook_size, flat.numel()),
    }
