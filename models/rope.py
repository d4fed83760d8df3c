"""Axial rotary position embedding (RoPE) with interleaved pairs, for integer positions on any number of axes.

head_dim is split into ``n_axes`` equal chunks (each even); chunk ``a`` rotates its pairs ``(x[2i], x[2i+1])`` by
``pos[a] * base ** (-2i / chunk)``. Tables are built once per position set (a 1-D chunk index for the IMU, the
(row, column) patch grid for frames) and shared by every attention layer of a transformer.
"""

from __future__ import annotations

import torch
from torch import Tensor


def rope_tables(positions: Tensor, head_dim: int, base: float = 10000.0) -> tuple[Tensor, Tensor]:
    """Integer positions (N, n_axes) -> (cos, sin), each (N, head_dim) float32, pair-interleaved."""
    if positions.ndim != 2:
        raise ValueError(f"positions must be (N, n_axes), got shape {tuple(positions.shape)}")
    n_axes = positions.shape[1]
    chunk = head_dim // n_axes
    if chunk * n_axes != head_dim or chunk % 2:
        raise ValueError(f"head_dim {head_dim} must split into {n_axes} equal even chunks for axial RoPE")
    inv_freq = base ** (-torch.arange(0, chunk, 2, dtype=torch.float32, device=positions.device) / chunk)
    angles = positions.to(torch.float32)[:, :, None] * inv_freq  # (N, n_axes, chunk / 2)
    angles = angles.repeat_interleave(2, dim=-1).reshape(positions.shape[0], head_dim)
    return angles.cos(), angles.sin()


def apply_rope(x: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
    """Rotate x (B, heads, N, head_dim) by tables (N, head_dim); keeps x's dtype and norm per pair."""
    pairs = x.unflatten(-1, (-1, 2))
    rotated = torch.stack((-pairs[..., 1], pairs[..., 0]), dim=-1).flatten(-2)
    return x * cos.to(x.dtype) + rotated * sin.to(x.dtype)


def sequence_positions(n: int, device: torch.device | None = None) -> Tensor:
    """1-D positions 0..n-1 as (n, 1) int64."""
    return torch.arange(n, device=device).unsqueeze(1)


def grid_positions(rows: int, cols: int, device: torch.device | None = None) -> Tensor:
    """Row-major (row, col) positions of a rows x cols grid as (rows * cols, 2) int64."""
    r, c = torch.meshgrid(torch.arange(rows, device=device), torch.arange(cols, device=device), indexing="ij")
    return torch.stack((r.reshape(-1), c.reshape(-1)), dim=1)
