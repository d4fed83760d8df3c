"""Parameter counts by part and meta-device FLOP counts of an MAE encoder.

The paper's encoder counts (latency table: late fusion 3+2+4 83.7 M, early fusion W=768 D=12 85.0 M) are the
transformer blocks (`encoder_blocks`: spatial + temporal + cross-modal, biases and norm gains included); the
front-ends (patch embeds, IMU ConvAttn) and the final norm add about 1.1 M (late) / 1.4 M (early) on top
(`encoder`). FLOPs are counted with FlopCounterMode on the meta device, where SDPA is counted (on CPU tensors torch
2.13 counts 0 for `_scaled_dot_product_flash_attention_for_cpu`).
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from models.fusion_encoder import FusionEncoder
from models.mae import MaskedAutoencoder
from models.masking import Masks, full_masks


def _count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def parameter_counts(model: MaskedAutoencoder) -> dict[str, int]:
    """Parameters by part: front_ends, spatial, temporal, cross, encoder_blocks (the three stacks), encoder (all of
    it: front-ends, stacks, final norm), decoder, total."""
    enc = model.encoder
    counts = {"front_ends": _count(enc.front_ends), "spatial": _count(enc.spatial), "temporal": _count(enc.temporal),
              "cross": _count(enc.cross)}
    counts["encoder_blocks"] = counts["spatial"] + counts["temporal"] + counts["cross"]
    counts["encoder"] = _count(enc)
    counts["decoder"] = _count(model.decoder)
    counts["total"] = _count(model)
    return counts


def encoder_flops(model: MaskedAutoencoder | FusionEncoder, batch: int = 1, masks: Masks | None = None) -> int:
    """FLOPs of one encoder forward pass over `batch` windows (default masks: every token visible, as at inference),
    counted on a meta-device copy (the model itself is not touched)."""
    encoder = model.encoder if isinstance(model, MaskedAutoencoder) else model
    meta = encoder if next(encoder.parameters()).is_meta else copy.deepcopy(encoder).to("meta")
    masks = full_masks(encoder.specs, batch) if masks is None else masks
    inputs = {s.name: torch.zeros((batch, *s.input_shape), device="meta") for s in encoder.specs}
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        meta(inputs, {name: m.to("meta") for name, m in masks.items()})
    return int(counter.get_total_flops())
