"""The MAE encoder on visible tokens: per-modality front-ends, then spatial, temporal and cross-modal transformers.

Late fusion (the paper's appendix "The multi-modal late-fusion MAE architecture"), for each modality: the front-end
embeds every patch or chunk, the kept tubes are gathered, then
* spatial: `spatial_depth` blocks over the kept tubes of each frame (frame modalities; own weights per modality);
* temporal: `temporal_depth` blocks along each kept tube, its T steps ("tubelet attention"; own weights per
  modality). The IMU, one sequence of chunk tokens, attends over its kept chunks. With `full_attention` every
  modality attends over all of its visible tokens instead (the paper's "w/ full attention" variant);
then the visible tokens of all modalities are packed into one sequence and
* cross-modal: `cross_depth` blocks over all of them, and a final RMSNorm.
Early fusion is the same code with spatial_depth = temporal_depth = 0: one flat transformer over all visible tokens.
Every attention layer uses the 4-D RoPE (`models.rope4d`) of its tokens' window positions.

Packed layout: per modality (in table order) its `steps x K` slots, time-major, K = the batch's largest kept-tube
count of that modality, kept tubes in ascending order, padding at the end of each step (`valid` False, zero
features). A modality that no sample keeps has no slots; a sample that keeps none of a modality's tubes has only
padding there, which never serves as a key for a valid token (`models.masked_blocks`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from models.blocks import RMSNorm
from models.front_ends import ImuEmbed, PatchEmbed
from models.masked_blocks import BlockStack
from models.masking import Masks, TubeMask
from models.modalities import ModalitySpec, window_offsets
from models.presets import Modality
from models.rope4d import gather_tables, window_rope_tables


@dataclass(frozen=True)
class EncoderConfig:
    """Widths and depths of a fusion encoder (paper late fusion: 576, 9 heads, MLP 4, depths 3 / 2 / 3)."""

    dim: int
    heads: int
    mlp_ratio: float
    spatial_depth: int
    temporal_depth: int
    cross_depth: int
    full_attention: bool = False
    imu_conv_width: int = 64  # IMU front-end: conv channels 6 -> imu_conv_width -> imu_token_dim -> imu_token_dim
    imu_token_dim: int = 128
    imu_pool_heads: int = 4

    def __post_init__(self) -> None:
        if self.cross_depth < 1 or self.spatial_depth < 0 or self.temporal_depth < 0:
            raise ValueError(f"encoder depths must be spatial >= 0, temporal >= 0, cross >= 1, got {self}")


@dataclass(frozen=True)
class EncoderOutput:
    """Encoded visible tokens in the packed layout (module docstring); L packed slots, N window tokens.

    tokens (B, L, dim): after the final RMSNorm, zero at padding. pre_norm (B, L, dim): the last block's output.
    layers: each cross-modal block's output (B, L, dim), before the norm (a DPT probe reading layers [1, 2, 3, 3]
    takes layers[0], [1], [2], [2]). valid (B, L) bool. window_index (B, L) int64: the window position of each slot
    (a placeholder at padding). packed_index (B, N) int64: the slot of each window token, L where it is masked.
    """

    tokens: Tensor
    pre_norm: Tensor
    layers: list[Tensor]
    valid: Tensor
    window_index: Tensor
    packed_index: Tensor

    @property
    def window_visible(self) -> Tensor:
        """(B, N) bool: the window tokens the encoder saw."""
        return self.packed_index < self.tokens.shape[1]

    def to_window(self, x: Tensor | None = None) -> Tensor:
        """Packed (B, L, C) features (default: `tokens`) -> (B, N, C) in window order, zero at masked tokens."""
        x = self.tokens if x is None else x
        padded = torch.cat([x, x.new_zeros(x.shape[0], 1, x.shape[2])], dim=1)
        return padded.gather(1, self.packed_index[..., None].expand(-1, -1, x.shape[2]))


def _packed_index(specs: tuple[ModalitySpec, ...], masks: Masks) -> Tensor:
    """(B, N_window) int64 slot of each window token in the packed layout, or L (the slot count) where masked."""
    parts, start = [], 0
    for spec in specs:
        mask = masks[spec.name]
        k = mask.index.shape[1]
        rank = mask.visible.long().cumsum(dim=1) - 1  # (B, tubes): a kept tube's place among the kept
        step = torch.arange(spec.steps, device=rank.device)[:, None] * k
        slot = (start + step + rank[:, None, :]).flatten(1)  # (B, steps * tubes), time-major
        parts.append(torch.where(mask.visible_tokens(spec.steps), slot, -1))
        start += spec.steps * k
    packed = torch.cat(parts, dim=1)
    return torch.where(packed < 0, start, packed)


class FusionEncoder(nn.Module):
    """Front-ends + spatial / temporal / cross-modal transformers over the visible tokens (module docstring)."""

    rope_cos: Tensor
    rope_sin: Tensor

    def __init__(self, specs: tuple[ModalitySpec, ...], config: EncoderConfig) -> None:
        super().__init__()
        self.specs, self.config = specs, config
        self.offsets = window_offsets(specs)
        c = config
        self.front_ends = nn.ModuleDict({
            s.name: ImuEmbed(s, c.dim, c.imu_conv_width, c.imu_token_dim, c.imu_pool_heads) if s.is_sequence
            else PatchEmbed(s, c.dim)
            for s in specs
        })  # fmt: skip
        self.spatial = nn.ModuleDict({
            s.name: BlockStack(c.spatial_depth, c.dim, c.heads, c.mlp_ratio)
            for s in specs if c.spatial_depth and not s.is_sequence
        })  # fmt: skip
        self.temporal = nn.ModuleDict(
            {s.name: BlockStack(c.temporal_depth, c.dim, c.heads, c.mlp_ratio) for s in specs if c.temporal_depth}
        )
        self.cross = BlockStack(c.cross_depth, c.dim, c.heads, c.mlp_ratio)
        self.norm = RMSNorm(c.dim)
        cos, sin = window_rope_tables(specs, self.cross.head_dim)
        self.register_buffer("rope_cos", cos, persistent=False)
        self.register_buffer("rope_sin", sin, persistent=False)

    def _run(self, stack: nn.Module, x: Tensor, window_index: Tensor, valid: Tensor | None) -> Tensor:
        cos, sin = gather_tables(self.rope_cos, self.rope_sin, window_index)
        out: Tensor = stack(x, cos, sin, valid)[-1]
        return out

    def _modality(self, spec: ModalitySpec, raw: Tensor, mask: TubeMask) -> tuple[Tensor, Tensor, Tensor]:
        """-> (features (B, steps, K, dim), valid (B, steps, K) bool, window_index (B, steps, K) int64)."""
        x = self.front_ends[spec.name](raw)  # (B, steps, tubes, dim)
        b, steps, _, dim = x.shape
        k = mask.index.shape[1]
        x = x.gather(2, mask.index[:, None, :, None].expand(b, steps, k, dim))
        valid = mask.valid[:, None, :].expand(b, steps, k)
        x = x * valid[..., None].to(x.dtype)
        step = torch.arange(steps, device=x.device)[:, None] * spec.tubes
        window_index = self.offsets[spec.name] + step + mask.index[:, None, :]
        if k and spec.name in self.spatial:  # over the kept tubes of each frame
            x = self._run(self.spatial[spec.name], x.flatten(0, 1), window_index.flatten(0, 1), valid.flatten(0, 1))
            x = x.unflatten(0, (b, steps))
        if k and spec.name in self.temporal:
            if self.config.full_attention or spec.is_sequence:  # over all visible tokens of the modality
                x = self._run(self.temporal[spec.name], x.flatten(1, 2), window_index.flatten(1, 2),
                              valid.flatten(1, 2)).unflatten(1, (steps, k))
            else:  # along each tube: no padding inside a tube; padded tubes stay apart and are zeroed
                along = self._run(self.temporal[spec.name], x.transpose(1, 2).flatten(0, 1),
                                  window_index.transpose(1, 2).flatten(0, 1), None)
                x = along.unflatten(0, (b, k)).transpose(1, 2) * valid[..., None].to(x.dtype)
        return x, valid, window_index

    def forward(self, inputs: dict[Modality, Tensor], masks: Masks) -> EncoderOutput:
        """inputs {modality: raw (B, *spec.input_shape)}, masks {modality: TubeMask} -> EncoderOutput."""
        parts = [self._modality(spec, inputs[spec.name], masks[spec.name]) for spec in self.specs]
        x, valid, window_index = (torch.cat([p[i].flatten(1, 2) for p in parts], dim=1) for i in range(3))
        cos, sin = gather_tables(self.rope_cos, self.rope_sin, window_index)
        layers = self.cross(x, cos, sin, valid)
        return EncoderOutput(self.norm(layers[-1]) * valid[..., None].to(x.dtype), layers[-1], layers, valid,
                             window_index, _packed_index(self.specs, masks))
