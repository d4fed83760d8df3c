"""The MAE decoder: learned mask tokens at the masked positions, a transformer over the whole window, FSQ heads.

Encoder tokens (B, L, enc_dim) -> Linear to dim (paper 576 -> 384) -> placed at their window positions, one learned
mask token per modality everywhere else (B, N_window, dim) -> `depth` pre-norm blocks with the 4-D RoPE over all
window tokens (paper TF-8, 12 heads, MLP 4; every sample has the same N, so no padding) -> RMSNorm -> a Linear per
modality to the 5 FSQ values: {modality: (B, N_s, 5)} in token order (`models.modalities`). The heads are linear,
as the paper's: the targets lie in [-1, 1] but the predictions are not squashed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from models.blocks import RMSNorm
from models.fusion_encoder import EncoderOutput
from models.masked_blocks import BlockStack
from models.modalities import FSQ_DIM, ModalitySpec, split_window
from models.presets import Modality
from models.rope4d import window_rope_tables


@dataclass(frozen=True)
class DecoderConfig:
    """Decoder width and depth (paper: 384, 8 blocks, 12 heads, MLP 4)."""

    dim: int = 384
    depth: int = 8
    heads: int = 12
    mlp_ratio: float = 4.0


class MAEDecoder(nn.Module):
    """Encoder output -> per-modality FSQ predictions over the whole window (module docstring)."""

    rope_cos: Tensor
    rope_sin: Tensor
    token_modality: Tensor

    def __init__(self, specs: tuple[ModalitySpec, ...], enc_dim: int, config: DecoderConfig) -> None:
        super().__init__()
        self.specs = specs
        self.embed = nn.Linear(enc_dim, config.dim)
        self.mask_tokens = nn.Parameter(torch.randn(len(specs), config.dim) * 0.02)
        self.blocks = BlockStack(config.depth, config.dim, config.heads, config.mlp_ratio)
        self.norm = RMSNorm(config.dim)
        self.heads = nn.ModuleDict({s.name: nn.Linear(config.dim, FSQ_DIM) for s in specs})
        cos, sin = window_rope_tables(specs, self.blocks.head_dim)
        self.register_buffer("rope_cos", cos, persistent=False)
        self.register_buffer("rope_sin", sin, persistent=False)
        which = torch.cat([torch.full((s.tokens,), i, dtype=torch.int64) for i, s in enumerate(specs)])
        self.register_buffer("token_modality", which, persistent=False)

    def forward(self, encoded: EncoderOutput) -> dict[Modality, Tensor]:
        """-> {modality: (B, N_s, 5)} predicted FSQ values for every token of the window."""
        x = encoded.to_window(self.embed(encoded.tokens))  # (B, N, dim), zero at masked tokens
        mask_tokens = self.mask_tokens[self.token_modality].to(x.dtype)  # (N, dim)
        x = torch.where(encoded.window_visible[..., None], x, mask_tokens)
        x = self.norm(self.blocks(x, self.rope_cos, self.rope_sin)[-1])
        return {name: self.heads[name](part) for name, part in split_window(x, self.specs).items()}
