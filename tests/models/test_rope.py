"""Axial RoPE: attention scores depend only on relative positions (per axis), rotation preserves norms, position 0
is the identity, in 1-D (IMU chunks) and 2-D (patch grid)."""

import pytest
import torch

from models.rope import apply_rope, grid_positions, rope_tables, sequence_positions

HEAD_DIM = 16


def _scores(q: torch.Tensor, k: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    cos, sin = rope_tables(positions, HEAD_DIM)
    return apply_rope(q, cos, sin) @ apply_rope(k, cos, sin).transpose(-1, -2)


@pytest.mark.parametrize(
    ("positions", "shift"),
    [
        (sequence_positions(16), (5,)),
        (grid_positions(4, 6), (3, 0)),
        (grid_positions(4, 6), (0, 7)),
        (grid_positions(4, 6), (11, -2)),
    ],
    ids=["1d", "2d-rows", "2d-cols", "2d-both"],
)
def test_scores_invariant_to_a_shift_on_each_axis(positions: torch.Tensor, shift: tuple[int, ...]) -> None:
    q, k = torch.randn(2, 3, positions.shape[0], HEAD_DIM), torch.randn(2, 3, positions.shape[0], HEAD_DIM)
    shifted = positions + torch.tensor(shift)
    assert torch.allclose(_scores(q, k, positions), _scores(q, k, shifted), atol=1e-4)


@pytest.mark.parametrize("n_axes", [1, 2])
def test_scores_do_depend_on_relative_position(n_axes: int) -> None:
    positions = sequence_positions(8) if n_axes == 1 else grid_positions(2, 4)
    q, k = torch.randn(1, 1, 8, HEAD_DIM), torch.randn(1, 1, 8, HEAD_DIM)
    cos, sin = rope_tables(positions, HEAD_DIM)
    cos_k, sin_k = rope_tables(positions.flip(0), HEAD_DIM)
    plain = apply_rope(q, cos, sin) @ apply_rope(k, cos, sin).transpose(-1, -2)
    moved = apply_rope(q, cos, sin) @ apply_rope(k, cos_k, sin_k).transpose(-1, -2)
    assert (plain - moved).abs().max() > 1e-2


def _pair_norms(x: torch.Tensor) -> torch.Tensor:
    return x.unflatten(-1, (-1, 2)).norm(dim=-1)


@pytest.mark.parametrize("positions", [sequence_positions(16), grid_positions(8, 16)], ids=["1d", "2d"])
def test_rotation_preserves_norm_and_is_identity_at_zero(positions: torch.Tensor) -> None:
    x = torch.randn(2, 4, positions.shape[0], HEAD_DIM)
    rotated = apply_rope(x, *rope_tables(positions, HEAD_DIM))
    assert torch.allclose(rotated.norm(dim=-1), x.norm(dim=-1), atol=1e-5)
    # interleaved pairs (x[2i], x[2i+1]) rotate as pairs
    assert torch.allclose(_pair_norms(rotated), _pair_norms(x), atol=1e-5)
    at_zero = apply_rope(x, *rope_tables(torch.zeros_like(positions), HEAD_DIM))
    assert torch.equal(at_zero, x)


def test_tables_layout() -> None:
    cos, sin = rope_tables(grid_positions(2, 3), HEAD_DIM)
    assert cos.shape == sin.shape == (6, HEAD_DIM) and cos.dtype == torch.float32
    assert torch.equal(cos[:, 0::2], cos[:, 1::2])  # interleaved pairs share an angle
    # the first half of head_dim follows the row axis, the second the column axis
    assert torch.equal(cos[0, :8], cos[1, :8]) and not torch.equal(cos[0, 8:], cos[1, 8:])
    assert not torch.equal(cos[0, :8], cos[3, :8]) and torch.equal(cos[0, 8:], cos[3, 8:])


@pytest.mark.parametrize(("head_dim", "n_axes"), [(18, 2), (12, 5), (10, 4)])
def test_head_dim_must_split_into_even_chunks(head_dim: int, n_axes: int) -> None:
    with pytest.raises(ValueError, match="equal even chunks"):
        rope_tables(torch.zeros(3, n_axes, dtype=torch.int64), head_dim)
