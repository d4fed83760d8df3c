"""Tokenizer configurations: the paper's table `tab:hparams_sensor_tokenizers` and a CPU-sized `tiny` preset.

`paper`: RGB 3x192x192 patch 16x16 (144 tokens), events 3x192x192 patch 12x12 (256), LiDAR 2x64x512 patch 8x16
(256), encoder TF-6 d=384, decoder TF-6 + Conv, 8 heads, MLP 2.0, batch 192; IMU 6x640 in 16 chunks of 40,
ConvAttn + TF-4 d=128, 4 heads, MLP 2, batch 2048; FSQ [8,8,8,8,5]; 60 epochs, lr 1e-3 OneCycle pct_start 0.1,
bf16-mixed, grad clip 0.5, EMA 0.999. Not in the paper, chosen here: CNN decoder width 256 (stages 256/128/64), IMU
conv width 64 (encoder 6-64-128-128, decoder features 64), weight decay 0.05.

`tiny`: the same patch sizes and code paths with d=64, depth 2, 4 heads, CNN width 32 (LiDAR 16), inputs RGB 3x64x64
(4x4 grid), events 3x48x48 (4x4), LiDAR 2x64x256 (the mini Ouster's 64x1024 cropped to the forward 90 deg; 8x16
grid), IMU 6x640, float32; the IMU windows augmented in training (its few windows are learnt by heart otherwise:
`stages.train_tokenizer.augment`). One training step (forward, loss, backward, Muon + AdamW step, grad clip, EMA
update) at batch 8, torch 2.13, on the shared 2-core CI VM at load average 2.6-3.5 (other jobs running), fastest of
20 steps: 1 thread: RGB 66 ms, events 51-59 ms, LiDAR 144-233 ms, IMU 50 ms. 2 threads on that contended VM: RGB 162
ms, events 219 ms, LiDAR 600 ms, IMU 40 ms, with medians up to 2.4 s (OpenMP threads spin-waiting for a core another
job holds); on a shared VM train the tiny preset with 1 thread (or OMP_WAIT_POLICY=PASSIVE).

For the IMU, ``input_hw`` is (channels, samples) and ``patch`` is (channels, chunk): a chunk spans every channel,
so the token grid is (1, n_chunks) and ``tokens_per_window`` works alike for all modalities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from models.frame_tokenizer import FrameTokenizer
from models.fsq import DEFAULT_LEVELS
from models.imu_tokenizer import ImuTokenizer
from pipeline.errors import ConfigError

Modality = Literal["rgb", "events", "lidar", "imu"]
PresetName = Literal["tiny", "paper"]
MODALITIES: tuple[Modality, ...] = ("rgb", "events", "lidar", "imu")
PRESETS: tuple[PresetName, ...] = ("tiny", "paper")


@dataclass(frozen=True)
class TokenizerConfig:
    """Architecture and training hyper-parameters of one modality's tokenizer."""

    modality: Modality
    in_channels: int
    out_channels: int  # LiDAR: 2 (log-range, validity logit)
    input_hw: tuple[int, int]  # (H, W) pixels; IMU: (channels, samples)
    patch: tuple[int, int]  # (ph, pw) pixels; IMU: (channels, chunk samples)
    dim: int
    enc_depth: int
    dec_depth: int
    heads: int
    mlp_ratio: float
    cnn_width: int  # frames: first CNN-decoder stage width; IMU: conv width (encoder layer 1 and decoder)
    fsq_levels: tuple[int, ...] = DEFAULT_LEVELS
    batch_size: int = 8
    lr: float = 1e-3
    weight_decay: float = 0.05
    pct_start: float = 0.1
    grad_clip: float = 0.5
    ema_decay: float = 0.999
    epochs: int = 60
    max_steps: int | None = None  # None: epochs x batches per epoch
    precision: Literal["bf16-mixed", "32"] = "bf16-mixed"
    augment: bool = False  # IMU: sign flips, time reversal, gains on training windows (train_tokenizer.augment)

    def __post_init__(self) -> None:
        (h, w), (ph, pw) = self.input_hw, self.patch
        if h % ph or w % pw:
            raise ConfigError(f"tokenizer {self.modality}: input {h}x{w} is not divisible by the patch {ph}x{pw}")
        if self.modality == "imu" and not (self.in_channels == self.out_channels == h == ph):
            raise ConfigError(f"tokenizer imu: channels must agree across in/out/input_hw/patch, got {self}")
        if self.dim % self.heads:
            raise ConfigError(f"tokenizer {self.modality}: dim {self.dim} is not divisible by heads {self.heads}")

    @property
    def grid(self) -> tuple[int, int]:
        """Token grid (rows, cols); IMU: (1, n_chunks)."""
        return self.input_hw[0] // self.patch[0], self.input_hw[1] // self.patch[1]

    @property
    def tokens_per_window(self) -> int:
        """Tokens per frame (RGB, events, LiDAR) or per IMU window."""
        return self.grid[0] * self.grid[1]

    @property
    def codebook_size(self) -> int:
        return math.prod(self.fsq_levels)


# modality: (channels in = out, paper input, tiny input, patch, tiny CNN width). LiDAR's tiny CNN is narrower: its
# 64x256 frame has 4x the pixels of the tiny RGB frame, and the full-resolution stage dominates the step time.
_FRAMES: dict[Modality, tuple[int, tuple[int, int], tuple[int, int], tuple[int, int], int]] = {
    "rgb": (3, (192, 192), (64, 64), (16, 16), 32),
    "events": (3, (192, 192), (48, 48), (12, 12), 32),
    "lidar": (2, (64, 512), (64, 256), (8, 16), 16),
}


def _paper(modality: Modality, channels: int, hw: tuple[int, int], patch: tuple[int, int]) -> TokenizerConfig:
    imu = modality == "imu"
    return TokenizerConfig(
        modality, channels, channels, hw, patch,
        dim=128 if imu else 384, enc_depth=4 if imu else 6, dec_depth=4 if imu else 6, heads=4 if imu else 8,
        mlp_ratio=2.0, cnn_width=64 if imu else 256, batch_size=2048 if imu else 192,
    )  # fmt: skip


def _tiny(
    modality: Modality, channels: int, hw: tuple[int, int], patch: tuple[int, int], width: int
) -> TokenizerConfig:
    return TokenizerConfig(
        modality, channels, channels, hw, patch, dim=64, enc_depth=2, dec_depth=2, heads=4, mlp_ratio=2.0,
        cnn_width=width, batch_size=8, epochs=3, precision="32", augment=modality == "imu",
    )  # fmt: skip


_PRESETS: dict[tuple[Modality, PresetName], TokenizerConfig] = {
    **{(m, "paper"): _paper(m, ch, paper_hw, patch) for m, (ch, paper_hw, _, patch, _) in _FRAMES.items()},
    **{(m, "tiny"): _tiny(m, ch, tiny_hw, patch, w) for m, (ch, _, tiny_hw, patch, w) in _FRAMES.items()},
    ("imu", "paper"): _paper("imu", 6, (6, 640), (6, 40)),
    ("imu", "tiny"): _tiny("imu", 6, (6, 640), (6, 40), 32),
}


def preset(modality: Modality, name: PresetName) -> TokenizerConfig:
    """The `tiny` or `paper` configuration of a modality's tokenizer."""
    try:
        return _PRESETS[(modality, name)]
    except KeyError:
        raise ConfigError(
            f"no tokenizer preset {name!r} for modality {modality!r}; modalities: {', '.join(MODALITIES)}, "
            f"presets: {', '.join(PRESETS)}"
        ) from None


def build_tokenizer(config: TokenizerConfig) -> FrameTokenizer | ImuTokenizer:
    """Instantiate the tokenizer a config describes (on the current default device)."""
    common = {"dim": config.dim, "enc_depth": config.enc_depth, "dec_depth": config.dec_depth,
              "heads": config.heads, "mlp_ratio": config.mlp_ratio, "fsq_levels": config.fsq_levels}
    if config.modality == "imu":
        return ImuTokenizer(channels=config.in_channels, samples=config.input_hw[1], chunk=config.patch[1],
                            conv_width=config.cnn_width, **common)  # type: ignore[arg-type]
    return FrameTokenizer(in_channels=config.in_channels, out_channels=config.out_channels,
                          input_hw=config.input_hw, patch=config.patch, cnn_width=config.cnn_width,
                          **common)  # type: ignore[arg-type]
