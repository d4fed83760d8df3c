"""Per-modality MAE front-ends: raw input -> one d-wide token per patch (frames) or chunk (IMU).

Frames (RGB, events, LiDAR): Conv2d with kernel = stride = the patch, applied to every frame:
(B, T, C, H, W) -> (B, T, gh * gw, dim), patches row-major. IMU: the ConvAttn front-end of the IMU tokenizer
(`models.imu_tokenizer`): per chunk three dilated Conv1d layers (kernel 5, dilations 1, 2, 4, channels
6 -> conv_width -> token_dim -> token_dim; paper 6-64-128-128), attention pooling with a learned query, RMSNorm, then
a Linear to dim: (B, 6, samples) -> (B, 1, n_chunks, dim). Both are local (a patch or chunk sees only its own
samples), so a masked patch cannot reach a visible token through the front-end.
"""

from __future__ import annotations

from torch import Tensor, nn

from models.blocks import RMSNorm
from models.imu_tokenizer import ENCODER_DILATIONS, AttentionPool, dilated_convs
from models.modalities import ModalitySpec


def _check_shape(spec: ModalitySpec, x: Tensor) -> None:
    if tuple(x.shape[1:]) != spec.input_shape:
        raise ValueError(f"{spec.name}: expected input (B, {', '.join(map(str, spec.input_shape))}), got "
                         f"{tuple(x.shape)}")


class PatchEmbed(nn.Module):
    """Conv2d patch embedding of each frame: (B, T, C, H, W) -> (B, T, gh * gw, dim)."""

    def __init__(self, spec: ModalitySpec, dim: int) -> None:
        super().__init__()
        self.spec = spec
        self.proj = nn.Conv2d(spec.in_channels, dim, kernel_size=spec.patch, stride=spec.patch)

    def forward(self, x: Tensor) -> Tensor:
        _check_shape(self.spec, x)
        tokens = self.proj(x.flatten(0, 1)).flatten(2).transpose(1, 2)  # (B*T, gh*gw, dim)
        return tokens.unflatten(0, x.shape[:2])


class ImuEmbed(nn.Module):
    """ConvAttn chunk embedding: (B, channels, samples) -> (B, 1, n_chunks, dim)."""

    def __init__(self, spec: ModalitySpec, dim: int, conv_width: int, token_dim: int, pool_heads: int) -> None:
        super().__init__()
        self.spec = spec
        self.chunk = spec.patch[1]
        self.convs = dilated_convs((spec.in_channels, conv_width, token_dim, token_dim), ENCODER_DILATIONS)
        self.pool = AttentionPool(token_dim, pool_heads)
        self.pool_norm = RMSNorm(token_dim)
        self.proj = nn.Linear(token_dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        _check_shape(self.spec, x)
        b, n = x.shape[0], self.spec.tubes
        chunks = x.unflatten(2, (n, self.chunk)).transpose(1, 2).flatten(0, 1)  # (B*n, channels, chunk)
        pooled = self.pool_norm(self.pool(self.convs(chunks).transpose(1, 2)))  # (B*n, token_dim)
        return self.proj(pooled).unflatten(0, (b, 1, n))
