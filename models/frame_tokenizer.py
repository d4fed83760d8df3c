"""FSQ tokenizer for frame-like sensors (RGB, event filter-bank channels, LiDAR range images).

x (B, C_in, H, W) float -> Conv2d patch embed (kernel = stride = (ph, pw)) -> encoder TF with 2-D RoPE over the
(gh, gw) patch grid -> Linear to the FSQ latent -> FSQ -> Linear back to dim -> decoder TF with 2-D RoPE ->
`ConvDecoder` -> reconstruction (B, C_out, H, W). One token per patch: gh*gw = (H/ph)*(W/pw) tokens per frame.
"""

from __future__ import annotations

from torch import Tensor, nn

from models.blocks import Transformer
from models.conv_decoder import ConvDecoder
from models.fsq import FSQ
from models.rope import grid_positions, rope_tables


class FrameTokenizer(nn.Module):
    """Patch tokenizer with a transformer encoder, FSQ bottleneck, transformer + CNN decoder."""

    # Linears that go to AdamW rather than Muon (see models.optim): the projections into and out of the latent.
    adamw_linears = ("to_latent", "from_latent")
    rope_cos: Tensor
    rope_sin: Tensor

    def __init__(
        self,
        *,
        in_channels: int,
        out_channels: int,
        input_hw: tuple[int, int],
        patch: tuple[int, int],
        dim: int,
        enc_depth: int,
        dec_depth: int,
        heads: int,
        mlp_ratio: float,
        fsq_levels: tuple[int, ...],
        cnn_width: int,
    ) -> None:
        super().__init__()
        (h, w), (ph, pw) = input_hw, patch
        if h % ph or w % pw:
            raise ValueError(f"input {h}x{w} is not divisible by the patch {ph}x{pw}")
        self.in_channels, self.input_hw, self.patch = in_channels, (h, w), (ph, pw)
        self.grid = (h // ph, w // pw)
        self.patch_embed = nn.Conv2d(in_channels, dim, kernel_size=patch, stride=patch)
        self.encoder = Transformer(enc_depth, dim, heads, mlp_ratio)
        self.fsq = FSQ(fsq_levels)
        self.to_latent = nn.Linear(dim, self.fsq.dim)
        self.from_latent = nn.Linear(self.fsq.dim, dim)
        self.decoder = Transformer(dec_depth, dim, heads, mlp_ratio)
        self.conv_decoder = ConvDecoder(dim, cnn_width, out_channels, patch)
        cos, sin = rope_tables(grid_positions(*self.grid), self.encoder.head_dim)
        self.register_buffer("rope_cos", cos, persistent=False)
        self.register_buffer("rope_sin", sin, persistent=False)

    @property
    def tokens_per_frame(self) -> int:
        """gh * gw, the number of codes per frame."""
        return self.grid[0] * self.grid[1]

    def encode(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """x (B, C_in, H, W) -> (codes (B, gh, gw, n_levels) float32 in [-1, 1], indices (B, gh, gw) int64)."""
        if tuple(x.shape[1:]) != (self.in_channels, *self.input_hw):
            raise ValueError(
                f"expected input (B, {self.in_channels}, {self.input_hw[0]}, {self.input_hw[1]}), got {tuple(x.shape)}"
            )
        tokens = self.patch_embed(x).flatten(2).transpose(1, 2)  # (B, gh*gw, dim)
        codes, indices = self.fsq(self.to_latent(self.encoder(tokens, self.rope_cos, self.rope_sin)))
        self.fsq.check_indices(indices)
        return codes.unflatten(1, self.grid), indices.unflatten(1, self.grid)

    def decode(self, codes: Tensor) -> Tensor:
        """codes (B, gh, gw, n_levels) -> reconstruction (B, C_out, H, W)."""
        tokens = self.decoder(self.from_latent(codes.flatten(1, 2)), self.rope_cos, self.rope_sin)
        return self.conv_decoder(tokens.transpose(1, 2).unflatten(2, self.grid))

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """x (B, C_in, H, W) -> (reconstruction (B, C_out, H, W), codes, indices) as in `encode`."""
        codes, indices = self.encode(x)
        return self.decode(codes), codes, indices
