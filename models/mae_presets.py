"""MAE configurations: the paper's late fusion and its baselines (`paper`), and CPU-sized versions (`tiny`).

paper (tables `tab:hparams_late_fusion`, `tab:probe_encoders`, `tab:hmae_latency`):
* late_fusion: RGB / events / LiDAR / IMU as `models.modalities` (T = 8; 1152 + 2048 + 2048 + 16 tokens),
  d = 576, 9 heads, MLP 4; spatial TF-3 per frame modality, temporal TF-2 per modality (the IMU's over its chunks),
  cross-modal TF-3 (`cross_depth=4` for the parameter-matched latency comparison); decoder TF-8, d = 384, 12 heads,
  MLP 4; Dirichlet tube masking.
* early_fusion: the same front-ends and masking, one flat TF-12 at W = 768, 12 heads, MLP 4.
* rgb_image: RGB only, T = 1, ViT-B (TF-12, 768, 12 heads); random patch masking at keep 0.2 (ratio 0.8, the fusion
  models' mean ratio).
* rgb_video: RGB only, T = 8, ViT-B; tube masking at keep 0.2.
The decoder is the same everywhere. Not in the paper, chosen here: the IMU front-end widths are the IMU
tokenizer's (conv 6-64-128-128, attention pool at 128 with 4 heads, then Linear to d); every block has biases and
RMSNorm as `models.blocks`.

tiny: the tokenizers' tiny inputs (RGB 3x64x64 -> 4x4, events 3x48x48 -> 4x4, LiDAR 2x64x256 -> 8x16, IMU 6x640 in
16 chunks), T = 8 (tests pass fewer frames), late fusion d = 96, 4 heads, MLP 2, depths 1 / 1 / 2; flat models
d = 128, 4 heads, depth 2; decoder d = 64, depth 2, 4 heads, MLP 2; the IMU front-end of the tiny IMU tokenizer.
"""

from __future__ import annotations

from typing import Literal

from models.fusion_encoder import EncoderConfig
from models.mae import MAEConfig
from models.mae_decoder import DecoderConfig
from models.masking import MaskingConfig
from models.modalities import modality_table
from models.presets import MODALITIES, PresetName
from models.presets import preset as tokenizer_preset

Architecture = Literal["late_fusion", "early_fusion", "rgb_image", "rgb_video"]
ARCHITECTURES: tuple[Architecture, ...] = ("late_fusion", "early_fusion", "rgb_image", "rgb_video")
FRAMES = 8  # frames a window (T)

# (dim, heads, mlp_ratio, spatial, temporal, cross) per preset: late fusion and the flat (early / RGB-only) models
_LATE: dict[PresetName, tuple[int, int, float, int, int, int]] = {"paper": (576, 9, 4.0, 3, 2, 3),
                                                                  "tiny": (96, 4, 2.0, 1, 1, 2)}
_FLAT: dict[PresetName, tuple[int, int, float, int, int, int]] = {"paper": (768, 12, 4.0, 0, 0, 12),
                                                                  "tiny": (128, 4, 2.0, 0, 0, 2)}
_DECODER: dict[PresetName, DecoderConfig] = {"paper": DecoderConfig(384, 8, 12, 4.0),
                                             "tiny": DecoderConfig(64, 2, 4, 2.0)}


def mae_preset(
    architecture: Architecture,
    preset: PresetName = "paper",
    *,
    cross_depth: int | None = None,
    full_attention: bool = False,
    frames: int | None = None,
) -> MAEConfig:
    """The configuration of `architecture` at `preset` size; `cross_depth` (late fusion: 3 in the paper's model, 4
    in its latency table), `full_attention` (the "w/ full attention" variant) and `frames` override the preset."""
    if architecture not in ARCHITECTURES:
        raise ValueError(f"unknown MAE architecture {architecture!r}; known: {', '.join(ARCHITECTURES)}")
    rgb_only = architecture in ("rgb_image", "rgb_video")
    t = frames if frames is not None else 1 if architecture == "rgb_image" else FRAMES
    specs = modality_table(preset, t, ("rgb",) if rgb_only else MODALITIES)
    dim, heads, mlp, spatial, temporal, cross = (_LATE if architecture == "late_fusion" else _FLAT)[preset]
    imu = tokenizer_preset("imu", preset)
    encoder = EncoderConfig(
        dim, heads, mlp, spatial, temporal, cross if cross_depth is None else cross_depth, full_attention,
        imu_conv_width=imu.cnn_width, imu_token_dim=imu.dim, imu_pool_heads=imu.heads,
    )  # fmt: skip
    masking = MaskingConfig(policy="fixed") if rgb_only else MaskingConfig()
    return MAEConfig(f"{architecture}/{preset}", specs, encoder, _DECODER[preset], masking)
