"""4-D RoPE over (t, u1, u2, s) with per-sample gathered tables: scores depend only on position differences on each
of the four axes (real-valued IMU times included), the rotation preserves norms, and each axis matters."""

import pytest
import torch

from models.masked_blocks import MaskedAttention
from models.modalities import modality_table, window_positions
from models.rope import apply_rope, rope_tables
from models.rope4d import gather_tables, window_rope_tables

HEAD_DIM = 32
SPECS = modality_table("tiny", 2)


def _scores(q: torch.Tensor, k: torch.Tensor, positions: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    cos, sin = gather_tables(*rope_tables(positions, HEAD_DIM), index)  # (B, 1, L, hd)
    return apply_rope(q, cos, sin) @ apply_rope(k, cos, sin).transpose(-1, -2)


def _kept_index(b: int, n: int, length: int) -> torch.Tensor:
    return torch.stack([torch.randperm(n)[:length] for _ in range(b)])  # a different token subset per sample


@pytest.mark.parametrize("axis", [0, 1, 2, 3], ids=["t", "u1", "u2", "s"])
def test_scores_invariant_to_a_shift_on_each_axis(axis: int) -> None:
    positions = window_positions(SPECS)
    index = _kept_index(3, positions.shape[0], 40)
    q, k = torch.randn(3, 2, 40, HEAD_DIM), torch.randn(3, 2, 40, HEAD_DIM)
    shifted = positions.clone()
    shifted[:, axis] += 5.5
    assert torch.allclose(_scores(q, k, positions, index), _scores(q, k, shifted, index), atol=1e-4)


@pytest.mark.parametrize("axis", [0, 1, 2, 3], ids=["t", "u1", "u2", "s"])
def test_scores_depend_on_each_axis(axis: int) -> None:
    positions = window_positions(SPECS)
    index = _kept_index(1, positions.shape[0], 40)
    q, k = torch.randn(1, 1, 40, HEAD_DIM), torch.randn(1, 1, 40, HEAD_DIM)
    moved = positions.clone()
    moved[index[0, :20], axis] += 1.0  # half the tokens move on one axis: their differences to the rest change
    assert (_scores(q, k, positions, index) - _scores(q, k, moved, index)).abs().max() > 1e-2


def test_rotation_preserves_norm_and_is_identity_at_zero() -> None:
    cos, sin = window_rope_tables(SPECS, HEAD_DIM)
    x = torch.randn(2, 4, cos.shape[0], HEAD_DIM)
    rotated = apply_rope(x, cos, sin)
    assert torch.allclose(rotated.norm(dim=-1), x.norm(dim=-1), atol=1e-5)
    pairs = rotated.unflatten(-1, (-1, 2)).norm(dim=-1)
    assert torch.allclose(pairs, x.unflatten(-1, (-1, 2)).norm(dim=-1), atol=1e-5)
    assert torch.equal(apply_rope(x, *rope_tables(torch.zeros(cos.shape[0], 4), HEAD_DIM)), x)


def test_gathered_tables_equal_the_window_tables_in_attention() -> None:
    attn = MaskedAttention(64, 2)
    cos, sin = window_rope_tables(SPECS, 32)
    x = torch.randn(2, cos.shape[0], 64)
    everything = torch.arange(cos.shape[0]).expand(2, -1)
    assert torch.allclose(attn(x, cos, sin), attn(x, *gather_tables(cos, sin, everything)), atol=1e-6)
