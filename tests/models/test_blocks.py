"""Transformer blocks: shapes, RMSNorm in float32 under bf16, and token-order equivariance with RoPE."""

import torch

from models.blocks import RMSNorm, Transformer
from models.rope import grid_positions, rope_tables


def test_rmsnorm_normalises_in_float32_and_keeps_dtype() -> None:
    x = (100 * torch.randn(4, 7, 32)).to(torch.bfloat16)
    y = RMSNorm(32)(x)
    assert y.dtype == torch.bfloat16
    rms = y.float().pow(2).mean(dim=-1).sqrt()
    assert torch.allclose(rms, torch.ones_like(rms), atol=1e-2)


def test_transformer_shapes_and_permutation_equivariance() -> None:
    model = Transformer(depth=2, dim=32, heads=4, mlp_ratio=2.0).eval()
    assert model.head_dim == 8 and len(model.blocks) == 2
    assert model.blocks[0].mlp.fc1.out_features == 64
    positions = grid_positions(3, 4)
    x = torch.randn(2, 12, 32)
    out = model(x, *rope_tables(positions, model.head_dim))
    assert out.shape == x.shape
    # permuting tokens together with their positions permutes the output: no hidden dependence on order
    perm = torch.randperm(12)
    out_perm = model(x[:, perm], *rope_tables(positions[perm], model.head_dim))
    assert torch.allclose(out_perm, out[:, perm], atol=1e-5)
    # ...but the positions are used: the same tokens at other positions give another output
    assert not torch.allclose(model(x[:, perm], *rope_tables(positions, model.head_dim)), out[:, perm], atol=1e-3)
