"""The paper presets built on the meta device: token counts, widths / depths / heads, shapes of a forward pass,
encoder parameter counts against the paper (latency table: 83.7 M late fusion 3+2+4, 85.0 M early fusion;
evaluation table: 81.6 M late fusion 3+2+3, 86.2 M early fusion, 85.6 M RGB-only) and meta-device FLOPs."""

from typing import cast

import pytest
import torch
from torch import nn

from models.front_ends import PatchEmbed
from models.mae import MaskedAutoencoder
from models.mae_cost import encoder_flops, parameter_counts
from models.mae_presets import mae_preset
from models.masked_blocks import BlockStack, MaskedBlock


def _meta(architecture: str, **overrides: object) -> MaskedAutoencoder:
    with torch.device("meta"):
        return MaskedAutoencoder(mae_preset(architecture, "paper", **overrides))  # type: ignore[arg-type]


def _shape(module: nn.Module) -> tuple[int, int, int, int]:
    """(depth, dim, heads, MLP hidden width) of a block stack."""
    stack = cast(BlockStack, module)
    return len(stack.blocks), stack.dim, stack.heads, cast(MaskedBlock, stack.blocks[0]).mlp.fc1.out_features


def test_late_fusion_architecture() -> None:
    model = _meta("late_fusion")
    enc = model.encoder
    assert {s.name: s.tokens for s in model.specs} == {"rgb": 1152, "events": 2048, "lidar": 2048, "imu": 16}
    assert {m: _shape(s) for m, s in enc.spatial.items()} == {m: (3, 576, 9, 2304) for m in ("rgb", "events", "lidar")}
    assert {m: _shape(s) for m, s in enc.temporal.items()} == {m: (2, 576, 9, 2304) for m in ("rgb", "events", "lidar",
                                                                                              "imu")}
    assert _shape(enc.cross) == (3, 576, 9, 2304) and _shape(_meta("late_fusion", cross_depth=4).encoder.cross)[0] == 4
    assert _shape(model.decoder.blocks) == (8, 384, 12, 1536)
    assert (model.decoder.embed.in_features, model.decoder.embed.out_features) == (576, 384)
    assert {m: (h.in_features, h.out_features) for m, h in model.decoder.heads.items()} == {
        m: (384, 5) for m in ("rgb", "events", "lidar", "imu")}
    rgb, lidar = (cast(PatchEmbed, enc.front_ends[m]).proj for m in ("rgb", "lidar"))
    assert rgb.kernel_size == (16, 16) and lidar.kernel_size == lidar.stride == (8, 16)
    assert enc.rope_cos.shape == (5264, 64) and model.decoder.rope_cos.shape == (5264, 32)


def test_baseline_architectures() -> None:
    early = _meta("early_fusion")
    assert not early.encoder.spatial and not early.encoder.temporal
    assert _shape(early.encoder.cross) == (12, 768, 12, 3072) and len(early.specs) == 4
    image, video = _meta("rgb_image"), _meta("rgb_video")
    assert [(s.name, s.tokens) for s in image.specs] == [("rgb", 144)]
    assert [(s.name, s.tokens) for s in video.specs] == [("rgb", 1152)]
    assert image.config.masking.policy == video.config.masking.policy == "fixed"
    with pytest.raises(ValueError, match="unknown MAE architecture"):
        mae_preset("vit", "paper")  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("architecture", "overrides", "part", "paper_m", "tolerance"),
    [
        ("late_fusion", {"cross_depth": 4}, "encoder_blocks", 83.7, 0.002),  # latency table: blocks only
        ("late_fusion", {"cross_depth": 4}, "encoder", 83.7, 0.02),  # + front-ends and final norm: +1.35 %
        ("early_fusion", {}, "encoder_blocks", 85.0, 0.002),
        ("early_fusion", {}, "encoder", 85.0, 0.02),  # +1.7 %
        ("early_fusion", {}, "encoder", 86.2, 0.005),  # evaluation table (front-ends included)
        ("late_fusion", {}, "encoder", 81.6, 0.01),  # evaluation table, cross-modal 3: -0.9 %
        ("rgb_image", {}, "encoder", 85.6, 0.002),
    ],
)
def test_encoder_parameter_counts_match_the_paper(
    architecture: str, overrides: dict, part: str, paper_m: float, tolerance: float
) -> None:
    count = parameter_counts(_meta(architecture, **overrides))[part]
    assert abs(count / 1e6 - paper_m) <= tolerance * paper_m, f"{architecture} {part}: {count / 1e6:.3f} M"


def test_paper_forward_shapes_on_meta() -> None:
    model = _meta("late_fusion")
    masks = {m: mask.to("meta") for m, mask in model.sample_masks(2, torch.Generator().manual_seed(0)).items()}
    inputs = {s.name: torch.empty((2, *s.input_shape), device="meta") for s in model.specs}
    with torch.no_grad():
        encoded = model.encoder(inputs, masks)
        predictions = model.decoder(encoded)
    slots = sum(s.steps * masks[s.name].index.shape[1] for s in model.specs)
    assert encoded.tokens.shape == (2, slots, 576) and len(encoded.layers) == 3
    assert encoded.to_window().shape == (2, 5264, 576)
    assert {m: tuple(p.shape) for m, p in predictions.items()} == {
        "rgb": (2, 1152, 5), "events": (2, 2048, 5), "lidar": (2, 2048, 5), "imu": (2, 16, 5)}


def test_encoder_flops_late_fusion_is_cheaper_than_early_fusion() -> None:
    late, early = encoder_flops(_meta("late_fusion", cross_depth=4)), encoder_flops(_meta("early_fusion"))
    assert 0.25 < late / early < 0.45  # measured 643.7 / 1919.4 GFLOPs = 0.335 (B = 1, all 5264 tokens)
    assert encoder_flops(_meta("late_fusion", cross_depth=4, full_attention=True)) > late
