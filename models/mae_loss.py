"""The MAE loss: L1 against the frozen FSQ targets on all tokens, reported on masked and visible tokens apart.

A modality's L1 is the mean of |prediction - target| over its tokens in the batch and the 5 FSQ values; the total is
sum_s weight_s * L1_s (paper: weight 1 per modality). Visible tokens are easier (their FSQ code is a function of the
visible input), so a falling total can hide a flat masked loss: the masked and visible means are returned too.
"""

from __future__ import annotations

import torch
from torch import Tensor

from models.masking import Masks
from models.modalities import ModalitySpec
from models.presets import Modality


def mae_loss(
    predictions: dict[Modality, Tensor],
    targets: dict[Modality, Tensor],
    masks: Masks,
    specs: tuple[ModalitySpec, ...],
    weights: dict[Modality, float] | None = None,
) -> dict[str, Tensor]:
    """predictions {m: (B, N_s, 5)}, targets {m: (B, N_s, 5) or (B, T, gh, gw, 5)} in [-1, 1] ->
    {"loss": the weighted total (scalar, differentiable), m: L1 over all tokens, "m/masked", "m/visible"}.

    Masked and visible means are over the batch's masked (visible) tokens of m, 0 where there are none.
    """
    out: dict[str, Tensor] = {}
    total = predictions[specs[0].name].new_zeros((), dtype=torch.float32)
    for spec in specs:
        target = spec.flatten_tokens(targets[spec.name]).float()
        per_token = (predictions[spec.name].float() - target).abs().mean(dim=-1)  # (B, N_s)
        visible = masks[spec.name].visible_tokens(spec.steps).to(per_token.dtype)
        out[spec.name] = per_token.mean()
        out[f"{spec.name}/masked"] = (per_token * (1 - visible)).sum() / (1 - visible).sum().clamp(min=1)
        out[f"{spec.name}/visible"] = (per_token * visible).sum() / visible.sum().clamp(min=1)
        total = total + (1.0 if weights is None else weights[spec.name]) * out[spec.name]
    out["loss"] = total
    return out
