"""4-D RoPE over (t, u1, u2, s) for the MAEs: one table per window token, gathered per kept token.

Every window token has a position (t, u1, u2, s) (`models.modalities`: frame step or the IMU chunk's time, patch
row and column, modality index). `models.rope.rope_tables` turns them into pair-interleaved (cos, sin) tables with
head_dim split into four equal even chunks, one per axis (paper encoder 576 / 9 heads = 64: 16 per axis, 8
frequencies; decoder 384 / 12 = 32: 8 per axis). The rotation is exact for real-valued positions (the IMU's t is a
half-step), so q . k depends only on the position differences on each axis. The modality axis uses the same
frequencies as the others: with s in 0..3 its fastest pair turns 1 rad per modality step, so attention can tell the
modalities apart while no learned embedding is needed (the front-ends are per modality anyway).
"""

from __future__ import annotations

from torch import Tensor

from models.modalities import ModalitySpec, window_positions
from models.rope import rope_tables

AXES = 4


def window_rope_tables(specs: tuple[ModalitySpec, ...], head_dim: int) -> tuple[Tensor, Tensor]:
    """(cos, sin), each (N_window, head_dim) float32, for every window token in window order."""
    return rope_tables(window_positions(specs), head_dim)


def gather_tables(cos: Tensor, sin: Tensor, index: Tensor) -> tuple[Tensor, Tensor]:
    """Window tables (N_window, hd) and window positions index (B, L) int64 -> per-token (B, 1, L, hd) tables,
    broadcasting over heads in `models.rope.apply_rope`."""
    return cos[index].unsqueeze(1), sin[index].unsqueeze(1)
