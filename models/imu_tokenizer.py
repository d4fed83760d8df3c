"""FSQ tokenizer for IMU windows (the paper's "ConvAttn + TF-4", appendix "IMU tokenization architecture").

x (B, 6, T) float32 accelerometer + gyroscope, each window's mean removed and fixed-scaled (paper: T = 640 samples,
1.6 s at 400 Hz), is cut into T / chunk chunks (16 of 40 samples). Encoder, per chunk: 3 Conv1d layers, kernel 5,
dilations 1, 2, 4, channels 6 -> conv_width -> dim -> dim (paper preset 6-64-128-128: the paper lists three layers
but only the channel counts "6, 64, 128", so the third layer keeps 128; receptive field 29 samples, inside a chunk),
attention pooling with a learned query into one token, RMSNorm. Then a TF with 1-D RoPE across chunks, Linear to the
FSQ latent, FSQ. Decoder: Linear up, TF with 1-D RoPE, a per-chunk Linear that turns each token into `conv_width`
features for each of its samples, a 1-D sinusoidal positional encoding over the whole window, and 3 dilated Conv1d
layers (dilations 4, 2, 1, kernel 5) to the 6-channel series (B, 6, T).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn.functional import scaled_dot_product_attention

from models.blocks import RMSNorm, Transformer
from models.fsq import FSQ
from models.rope import rope_tables, sequence_positions

KERNEL = 5
ENCODER_DILATIONS = (1, 2, 4)
DECODER_DILATIONS = (4, 2, 1)


def sinusoidal_encoding(n: int, channels: int) -> Tensor:
    """Transformer sinusoidal encoding as (channels, n) float32: sin on even, cos on odd channels."""
    if channels % 2:
        raise ValueError(f"sinusoidal encoding needs an even channel count, got {channels}")
    inv_freq = 10000.0 ** (-torch.arange(0, channels, 2, dtype=torch.float32) / channels)
    angles = torch.arange(n, dtype=torch.float32)[:, None] * inv_freq  # (n, channels / 2)
    return torch.stack((angles.sin(), angles.cos()), dim=-1).reshape(n, channels).T.contiguous()


def dilated_convs(channels: tuple[int, ...], dilations: tuple[int, ...]) -> nn.Sequential:
    """Length-preserving Conv1d stack (kernel 5) with GELU between layers: channels[i] -> channels[i + 1]."""
    layers: list[nn.Module] = []
    for i, dilation in enumerate(dilations):
        if i:
            layers.append(nn.GELU())
        layers.append(
            nn.Conv1d(channels[i], channels[i + 1], KERNEL, padding=dilation * (KERNEL - 1) // 2, dilation=dilation)
        )
    return nn.Sequential(*layers)


class AttentionPool(nn.Module):
    """Multi-head attention of one learned query over a sequence: (M, L, dim) -> (M, dim)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.query = nn.Parameter(torch.randn(dim) * dim**-0.5)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        k, v = self.kv(x).unflatten(-1, (2, self.heads, -1)).permute(2, 0, 3, 1, 4)  # each (M, heads, L, hd)
        q = self.query.to(x.dtype).reshape(1, self.heads, 1, -1).expand(x.shape[0], -1, -1, -1)
        return self.proj(scaled_dot_product_attention(q, k, v).flatten(1))


class ImuTokenizer(nn.Module):
    """Chunked IMU tokenizer: (B, channels, samples) -> one FSQ code per chunk -> (B, channels, samples)."""

    # Linears that go to AdamW rather than Muon (see models.optim): the projections into and out of the latent.
    adamw_linears = ("to_latent", "from_latent")
    rope_cos: Tensor
    rope_sin: Tensor
    series_pe: Tensor

    def __init__(
        self,
        *,
        channels: int,
        samples: int,
        chunk: int,
        dim: int,
        enc_depth: int,
        dec_depth: int,
        heads: int,
        mlp_ratio: float,
        fsq_levels: tuple[int, ...],
        conv_width: int,
    ) -> None:
        super().__init__()
        if samples % chunk:
            raise ValueError(f"IMU window of {samples} samples is not divisible by the chunk length {chunk}")
        self.channels, self.samples, self.chunk = channels, samples, chunk
        self.n_chunks = samples // chunk
        self.conv_width = conv_width
        self.chunk_encoder = dilated_convs((channels, conv_width, dim, dim), ENCODER_DILATIONS)
        self.pool = AttentionPool(dim, heads)
        self.pool_norm = RMSNorm(dim)
        self.encoder = Transformer(enc_depth, dim, heads, mlp_ratio)
        self.fsq = FSQ(fsq_levels)
        self.to_latent = nn.Linear(dim, self.fsq.dim)
        self.from_latent = nn.Linear(self.fsq.dim, dim)
        self.decoder = Transformer(dec_depth, dim, heads, mlp_ratio)
        self.chunk_decoder = nn.Linear(dim, chunk * conv_width)
        self.series_decoder = dilated_convs((conv_width, conv_width, conv_width, channels), DECODER_DILATIONS)
        cos, sin = rope_tables(sequence_positions(self.n_chunks), self.encoder.head_dim)
        self.register_buffer("rope_cos", cos, persistent=False)
        self.register_buffer("rope_sin", sin, persistent=False)
        self.register_buffer("series_pe", sinusoidal_encoding(samples, conv_width), persistent=False)

    def encode(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """x (B, channels, samples) -> (codes (B, n_chunks, n_levels) float32, indices (B, n_chunks) int64)."""
        if tuple(x.shape[1:]) != (self.channels, self.samples):
            raise ValueError(f"expected IMU input (B, {self.channels}, {self.samples}), got {tuple(x.shape)}")
        b = x.shape[0]
        chunks = x.unflatten(2, (self.n_chunks, self.chunk)).transpose(1, 2).flatten(0, 1)  # (B*n, C, chunk)
        features = self.chunk_encoder(chunks).transpose(1, 2)  # (B*n, chunk, dim)
        tokens = self.pool_norm(self.pool(features)).unflatten(0, (b, self.n_chunks))  # (B, n, dim)
        codes, indices = self.fsq(self.to_latent(self.encoder(tokens, self.rope_cos, self.rope_sin)))
        self.fsq.check_indices(indices)
        return codes, indices

    def decode(self, codes: Tensor) -> Tensor:
        """codes (B, n_chunks, n_levels) -> reconstruction (B, channels, samples)."""
        tokens = self.decoder(self.from_latent(codes), self.rope_cos, self.rope_sin)  # (B, n, dim)
        per_sample = self.chunk_decoder(tokens).unflatten(2, (self.chunk, self.conv_width))  # (B, n, chunk, w)
        series = per_sample.flatten(1, 2).transpose(1, 2)  # (B, w, samples)
        return self.series_decoder(series + self.series_pe.to(series.dtype))

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """x (B, channels, samples) -> (reconstruction (B, channels, samples), codes, indices) as in `encode`."""
        codes, indices = self.encode(x)
        return self.decode(codes), codes, indices
