"""Frame tokenizer: encode/decode conventions and an overfit-one-batch run per tiny frame tokenizer.

The overfit runs use the tiny preset's architecture (widths, depths, patch sizes) on smaller frames so that each
stays within seconds on one CPU thread: RGB 32x32 (2x2 grid), events 48x48 (4x4), LiDAR 16x64 (2x4 grid of
anisotropic 8x16 patches).
"""

import dataclasses

import pytest
import torch

from models.frame_tokenizer import FrameTokenizer
from models.presets import build_tokenizer, preset
from tests.models.synthetic import overfit, structured_batch


def _tiny(modality: str, hw: tuple[int, int] | None = None) -> FrameTokenizer:
    cfg = preset(modality, "tiny")  # type: ignore[arg-type]
    model = build_tokenizer(dataclasses.replace(cfg, input_hw=hw) if hw else cfg)
    assert isinstance(model, FrameTokenizer)
    return model


def test_encode_decode_conventions() -> None:
    model = _tiny("lidar").eval()
    x = structured_batch("lidar", (2, 2, 64, 256), torch.Generator().manual_seed(1))
    with torch.no_grad():
        codes, indices = model.encode(x)
        recon, codes_fwd, indices_fwd = model(x)
        assert torch.equal(model.decode(codes), recon)
    assert codes.shape == (2, 8, 16, 5) and indices.shape == (2, 8, 16)
    assert torch.equal(codes, codes_fwd) and torch.equal(indices, indices_fwd)
    assert torch.equal(model.fsq.indices_to_codes(indices), codes)
    with pytest.raises(ValueError, match="expected input"):
        model.encode(torch.zeros(1, 2, 64, 512))


def test_bf16_autocast_forward_quantises_in_float32() -> None:
    model = _tiny("rgb")
    x = structured_batch("rgb", (2, 3, 64, 64), torch.Generator().manual_seed(2))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        recon, codes, indices = model(x)
    recon.float().abs().mean().backward()
    assert recon.dtype == torch.bfloat16 and codes.dtype == torch.float32
    assert torch.equal(model.fsq.indices_to_codes(indices), codes)
    assert model.patch_embed.weight.grad is not None and torch.isfinite(model.patch_embed.weight.grad).all()


def test_non_divisible_input_is_rejected() -> None:
    with pytest.raises(ValueError, match="not divisible"):
        FrameTokenizer(
            in_channels=3, out_channels=3, input_hw=(50, 64), patch=(16, 16), dim=32, enc_depth=1, dec_depth=1,
            heads=2, mlp_ratio=2.0, fsq_levels=(8, 8, 8, 8, 5), cnn_width=16,
        )  # fmt: skip


# modality: (overfit frame size, steps, metric, required fall of the metric, required margin under the best constant)
OVERFIT = {
    "rgb": ((32, 32), 80, "l1", 0.85, 0.3),
    "events": ((48, 48), 80, "active_l1", 0.85, 0.3),
    "lidar": ((16, 64), 120, "l1", 0.85, 0.3),
}


@pytest.mark.parametrize("modality", list(OVERFIT))
def test_overfit_one_batch(modality: str) -> None:
    hw, steps, metric, fall, margin = OVERFIT[modality]
    model = _tiny(modality, hw)
    x = structured_batch(modality, (4, model.in_channels, *hw), torch.Generator().manual_seed(0))  # type: ignore[arg-type]
    history = overfit(model, modality, x, steps, input_weight="patch_embed.weight")  # type: ignore[arg-type]
    first, last = history[0][metric], history[-1][metric]
    assert last < (1 - fall) * first, f"{metric} fell only from {first:.4f} to {last:.4f}"
    # and well below the best constant prediction (per-channel median over the batch, valid pixels for LiDAR)
    constant = _best_constant_l1(modality, x)
    assert last < margin * constant, f"{metric} {last:.4f} is not well below the best constant's {constant:.4f}"


def _best_constant_l1(modality: str, x: torch.Tensor) -> float:
    if modality == "lidar":
        log_range = x[:, 0][x[:, 1] > 0.5]
        return float((log_range - log_range.median()).abs().mean())
    if modality == "events":
        active = (x.abs() > 1e-3).any(dim=1, keepdim=True).expand_as(x)
        values = x[active]
        return float((values - values.median()).abs().mean())
    median = x.transpose(0, 1).flatten(1).median(dim=1).values.view(1, -1, 1, 1)
    return float((x - median).abs().mean())
