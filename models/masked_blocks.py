"""Transformer blocks with a key-padding mask, for token sets of different sizes per batch element.

Same parameters and pre-norm layout as `models.blocks.Block` (RMSNorm, RoPE attention, GELU MLP); attention goes
through scaled_dot_product_attention with a boolean attn_mask (True = the key takes part). Padded tokens are never
keys of valid queries. A padded query row still needs a key (a row without any is NaN in a hand-written softmax and
implementation-defined in SDPA), so in a sequence with no valid token at all key 0 stays open; the outputs of padded
rows carry no information and `BlockStack` zeroes them after every block.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn.functional import scaled_dot_product_attention

from models.blocks import Attention, Mlp, RMSNorm
from models.rope import apply_rope


def key_padding_mask(valid: Tensor) -> Tensor:
    """(B, N) bool valid tokens -> (B, 1, 1, N) SDPA mask: the valid keys, or key 0 where a row has none."""
    first = torch.arange(valid.shape[1], device=valid.device) == 0
    return (valid | (first & ~valid.any(dim=1, keepdim=True)))[:, None, None, :]


class MaskedAttention(Attention):
    """`models.blocks.Attention` with an optional SDPA attn_mask and per-token RoPE tables."""

    def forward(self, x: Tensor, cos: Tensor, sin: Tensor, attn_mask: Tensor | None = None) -> Tensor:
        """x (B, N, dim), cos/sin (N, hd) or (B, 1, N, hd), attn_mask (B, 1, 1, N) bool or None -> (B, N, dim)."""
        q, k, v = self.qkv(x).unflatten(-1, (3, self.heads, -1)).permute(2, 0, 3, 1, 4)  # each (B, heads, N, hd)
        out = scaled_dot_product_attention(apply_rope(q, cos, sin), apply_rope(k, cos, sin), v, attn_mask=attn_mask)
        return self.proj(out.transpose(1, 2).flatten(2))


class MaskedBlock(nn.Module):
    """Pre-norm block as `models.blocks.Block` (same parameter names), with a key-padding mask."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        self.norm1 = RMSNorm(dim)
        self.attn = MaskedAttention(dim, heads)
        self.norm2 = RMSNorm(dim)
        self.mlp = Mlp(dim, mlp_ratio)

    def forward(self, x: Tensor, cos: Tensor, sin: Tensor, attn_mask: Tensor | None = None) -> Tensor:
        """x (B, N, dim) -> (B, N, dim)."""
        x = x + self.attn(self.norm1(x), cos, sin, attn_mask)
        return x + self.mlp(self.norm2(x))


class BlockStack(nn.Module):
    """`depth` masked pre-norm blocks without a final norm; returns every block's output."""

    def __init__(self, depth: int, dim: int, heads: int, mlp_ratio: float) -> None:
        super().__init__()
        if depth < 1:
            raise ValueError(f"a block stack needs depth >= 1, got {depth}")
        if (dim // heads) % 8:
            raise ValueError(f"head_dim {dim}/{heads} must split into 4 even RoPE chunks (a multiple of 8)")
        self.dim, self.heads = dim, heads
        self.blocks = nn.ModuleList(MaskedBlock(dim, heads, mlp_ratio) for _ in range(depth))

    @property
    def head_dim(self) -> int:
        """Per-head width, the width the RoPE tables must have."""
        return self.dim // self.heads

    def forward(self, x: Tensor, cos: Tensor, sin: Tensor, valid: Tensor | None = None) -> list[Tensor]:
        """x (B, N, dim), tables (N, hd) or (B, 1, N, hd), valid (B, N) bool or None (all valid) -> the output of
        each block, (B, N, dim), zero at padded rows."""
        if x.shape[1] == 0:
            return [x] * len(self.blocks)
        attn_mask = None if valid is None else key_padding_mask(valid)
        keep = None if valid is None else valid.unsqueeze(-1).to(x.dtype)
        outputs = []
        for block in self.blocks:
            x = block(x, cos, sin, attn_mask)
            if keep is not None:
                x = x * keep
            outputs.append(x)
        return outputs
