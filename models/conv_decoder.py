"""The paper's CNN decoder for frame tokenizers: a token grid (B, dim, gh, gw) -> an image (B, C_out, gh*ph, gw*pw).

Three upsampling stages, each: 3x3 conv expanding the channels by the stage factor fh*fw, a pixel-shuffle reshape
into space (anisotropic factors allowed, e.g. LiDAR 8x16 patches), a residual block (GroupNorm-GELU-3x3 conv twice
plus a skip) and a dilated residual block (dilation 2). Widths are ``width, width/2, width/4``; a final
GroupNorm-GELU-3x3 conv projects to the output channels. The expanding convs use ICNR init (every sub-pixel
position starts with the same kernel, i.e. nearest-neighbour upsampling), which avoids checkerboard artefacts.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn.functional import gelu

N_STAGES = 3


def upsample_factors(patch: int, stages: int = N_STAGES) -> tuple[int, ...]:
    """Split a patch size into `stages` integer factors whose product is `patch`, as balanced as the primes allow,
    largest first: 16 -> (4, 2, 2), 12 -> (3, 2, 2), 8 -> (2, 2, 2), 7 -> (7, 1, 1)."""
    if patch < 1:
        raise ValueError(f"patch size must be >= 1, got {patch}")
    primes, rest, p = [], patch, 2
    while rest > 1:
        while rest % p == 0:
            primes.append(p)
            rest //= p
        p += 1
    factors = [1] * stages
    for prime in sorted(primes, reverse=True):
        factors[factors.index(min(factors))] *= prime
    return tuple(sorted(factors, reverse=True))


def pixel_shuffle(x: Tensor, fh: int, fw: int) -> Tensor:
    """(B, C*fh*fw, H, W) -> (B, C, H*fh, W*fw); channel c*fh*fw + i*fw + j goes to sub-pixel (i, j)."""
    b, c, h, w = x.shape
    x = x.reshape(b, c // (fh * fw), fh, fw, h, w).permute(0, 1, 4, 2, 5, 3)
    return x.reshape(b, c // (fh * fw), h * fh, w * fw)


def group_count(channels: int) -> int:
    """GroupNorm groups: up to 32, with at least 4 channels per group where the width allows."""
    return math.gcd(32, max(channels // 4, 1))


class ResBlock(nn.Module):
    """x + (GroupNorm-GELU-3x3 conv) twice, convs with the given dilation; (B, C, H, W) -> same."""

    def __init__(self, channels: int, dilation: int = 1) -> None:
        super().__init__()
        self.norm1 = nn.GroupNorm(group_count(channels), channels)
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation)
        self.norm2 = nn.GroupNorm(group_count(channels), channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation)

    def forward(self, x: Tensor) -> Tensor:
        h = self.conv1(gelu(self.norm1(x)))
        return x + self.conv2(gelu(self.norm2(h)))


class UpStage(nn.Module):
    """3x3 conv to out_channels*fh*fw, pixel shuffle by (fh, fw), residual block, dilated residual block."""

    def __init__(self, in_channels: int, out_channels: int, fh: int, fw: int) -> None:
        super().__init__()
        self.fh, self.fw = fh, fw
        self.expand = nn.Conv2d(in_channels, out_channels * fh * fw, 3, padding=1)
        self.res = ResBlock(out_channels)
        self.dilated = ResBlock(out_channels, dilation=2)
        self._icnr_init()

    def _icnr_init(self) -> None:
        """Give all fh*fw sub-pixel outputs of a channel the same kernel and bias (nearest upsampling at init)."""
        repeats = self.fh * self.fw
        weight, bias = self.expand.weight, self.expand.bias
        assert bias is not None
        base_w = torch.empty_like(weight[: weight.shape[0] // repeats])
        nn.init.kaiming_uniform_(base_w, a=math.sqrt(5))
        with torch.no_grad():
            weight.copy_(base_w.repeat_interleave(repeats, dim=0))
            bias.copy_(bias[: bias.shape[0] // repeats].repeat_interleave(repeats))

    def forward(self, x: Tensor) -> Tensor:
        """(B, C_in, H, W) -> (B, C_out, H*fh, W*fw)."""
        upsampled = pixel_shuffle(self.expand(x), self.fh, self.fw).contiguous(memory_format=torch.channels_last)
        return self.dilated(self.res(upsampled))


class ConvDecoder(nn.Module):
    """Token grid (B, in_channels, gh, gw) -> image (B, out_channels, gh*ph, gw*pw) for patch (ph, pw)."""

    def __init__(self, in_channels: int, width: int, out_channels: int, patch: tuple[int, int]) -> None:
        super().__init__()
        if width % 2 ** (N_STAGES - 1):
            raise ValueError(f"CNN decoder width {width} must be divisible by {2 ** (N_STAGES - 1)} (halved per stage)")
        widths = [width // 2**k for k in range(N_STAGES)]
        factors = list(zip(upsample_factors(patch[0]), upsample_factors(patch[1])))
        self.stages = nn.Sequential(
            *(UpStage(c_in, c_out, fh, fw) for c_in, c_out, (fh, fw) in zip([in_channels, *widths], widths, factors))
        )
        self.out_norm = nn.GroupNorm(group_count(widths[-1]), widths[-1])
        self.out_conv = nn.Conv2d(widths[-1], out_channels, 3, padding=1)
        # the convs run in NHWC (weights and activations): ~35% faster on CPU (oneDNN), and the GPU AMP layout
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # (missing from torch's stubs)

    def forward(self, x: Tensor) -> Tensor:
        """(B, in_channels, gh, gw) -> contiguous (B, out_channels, gh*ph, gw*pw)."""
        x = x.contiguous(memory_format=torch.channels_last)
        return self.out_conv(gelu(self.out_norm(self.stages(x)))).contiguous()
