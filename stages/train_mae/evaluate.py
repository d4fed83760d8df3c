"""Scoring a pretrained MAE on held-out windows against the trivial baselines the issue names.

Per modality, over the masked tokens of `draws` mask draws per window (the training policy, from a fixed seed):

- `masked_l1`: the model's L1 (mean over tokens and the 5 FSQ values) against the frozen targets;
- `median_code_l1`: the per-dimension median of the training targets, the L1-optimal constant (`over_median` =
  masked_l1 / median_code_l1; a model that learned nothing scores about 1);
- `previous_l1`: copying the same tube's code from the previous time step (frames: tokens at t >= 1; IMU: the
  previous chunk, chunks 1..), with the model scored on exactly those tokens (`model_on_previous_l1`; None for
  a one-frame model, which has no previous step);
- `visible_l1`: the model on the visible tokens.

The cross-modal check (models with RGB and another frame modality): the masked-RGB L1 of one RGB mask per window
(keep 20 % of the tubes) with 20 % of the event and LiDAR tubes visible as well (a typical training draw: the keep
fractions add up to 0.6), against the same RGB mask with events and LiDAR fully masked; the IMU keeps all its
chunks in both. With the other sensors partly visible the model must do better. (Fully visible events and LiDAR
would be a mask the Dirichlet policy never draws: the model's answer there says little.)
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any

import torch
from torch.utils.data import DataLoader

from models.mae import MaskedAutoencoder
from models.masking import Masks, kept_counts, masks_from_visible, random_visible
from models.modalities import ModalitySpec
from models.presets import Modality
from stages.train_mae.data import MaeWindows

EVAL_SEED = 20_261_225
CROSS_MODAL_KEEP = 0.2  # share of each frame modality's tubes visible in the cross-modal check


def median_codes(train: MaeWindows) -> dict[str, torch.Tensor]:
    """{modality: (5,) per-dimension median of every training target token}."""
    per: dict[str, list[torch.Tensor]] = defaultdict(list)
    for i in range(len(train)):
        for m, t in train.targets(i).items():
            per[m].append(t)
    return {m: torch.cat(ts).median(dim=0).values for m, ts in per.items()}


def _previous(spec: ModalitySpec, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, N, 5) targets -> (the token one step earlier (B, N, 5), (N,) bool tokens that have one)."""
    shift = 1 if spec.is_sequence else spec.tubes
    prev = torch.roll(target, shifts=shift, dims=1)
    has = torch.arange(target.shape[1]) >= shift
    return prev, has


class _Sums:
    """Sums of per-token L1 and token counts, per key."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self.count: dict[str, float] = defaultdict(float)

    def add(self, key: str, per_token: torch.Tensor, select: torch.Tensor) -> None:
        self.total[key] += float((per_token * select).sum())
        self.count[key] += float(select.sum())

    def mean(self, key: str) -> float | None:
        """The mean L1 of `key`, None when no token was scored (e.g. no previous step in a one-frame model)."""
        return self.total[key] / self.count[key] if self.count[key] else None


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def _l1(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a.float() - b.float()).abs().mean(dim=-1)


@torch.no_grad()
def evaluate(model: MaskedAutoencoder, held: MaeWindows, medians: dict[str, torch.Tensor], device: torch.device,
             batch_size: int, draws: int) -> dict[str, Any]:
    """The held-out metrics of the module docstring (a dict of JSON-able numbers)."""
    model.eval()
    generator = torch.Generator().manual_seed(EVAL_SEED)
    sums = _Sums()
    cross = _Sums()
    specs = {s.name: s for s in model.specs}
    check_cross = "rgb" in specs and ({"events", "lidar"} & set(specs))
    for batch in DataLoader(held, batch_size=batch_size, shuffle=False):
        inputs = {m: x.to(device) for m, x in batch["inputs"].items()}
        targets = {m: t.to(device) for m, t in batch["targets"].items()}
        b = next(iter(targets.values())).shape[0]
        for _ in range(draws):
            masks = model.sample_masks(b, generator, device)
            preds = model(inputs, masks)
            for m, spec in specs.items():
                err = _l1(preds[m], targets[m])
                visible = masks[m].visible_tokens(spec.steps).float()
                masked = 1.0 - visible
                sums.add(f"{m}/masked", err, masked)
                sums.add(f"{m}/visible", err, visible)
                sums.add(f"{m}/median", _l1(medians[m].to(device).expand_as(targets[m]), targets[m]), masked)
                copied, has = _previous(spec, targets[m])
                masked_with_previous = masked * has.to(device).float()
                sums.add(f"{m}/previous", _l1(copied, targets[m]), masked_with_previous)
                sums.add(f"{m}/model_on_previous", err, masked_with_previous)
        if check_cross:
            _cross_modal(model, inputs, targets, b, generator, device, cross)
    out: dict[str, Any] = {}
    for m in specs:
        l1, median, prev = sums.mean(f"{m}/masked"), sums.mean(f"{m}/median"), sums.mean(f"{m}/previous")
        on_prev = sums.mean(f"{m}/model_on_previous")
        out[m] = {"masked_l1": l1, "visible_l1": sums.mean(f"{m}/visible"), "median_code_l1": median,
                  "over_median": _ratio(l1, median), "previous_l1": prev, "model_on_previous_l1": on_prev,
                  "over_previous": _ratio(on_prev, prev), "masked_tokens": sums.count[f"{m}/masked"]}
    if check_cross:
        with_others, alone = cross.mean("with_others"), cross.mean("alone")
        out["cross_modal"] = {"rgb_masked_l1_others_visible": with_others, "rgb_masked_l1_others_masked": alone,
                              "ratio": _ratio(with_others, alone)}
    return out


def _cross_modal(model: MaskedAutoencoder, inputs: dict[str, torch.Tensor], targets: dict[str, torch.Tensor],
                 b: int, generator: torch.Generator, device: torch.device, sums: _Sums) -> None:
    """Accumulate the masked-RGB L1 of one RGB mask with the other sensors partly visible and with events/LiDAR
    masked (module docstring)."""
    keep = torch.full((b,), CROSS_MODAL_KEEP)
    partly = {s.name: random_visible(kept_counts(keep, s.tubes), s.tubes, generator) for s in model.specs
              if not s.is_sequence}
    for key, others_visible in (("with_others", True), ("alone", False)):
        visible: dict[Modality, torch.Tensor] = {}
        for s in model.specs:
            if s.is_sequence:
                visible[s.name] = torch.ones((b, s.tubes), dtype=torch.bool)
            elif s.name == "rgb" or others_visible:
                visible[s.name] = partly[s.name]
            else:
                visible[s.name] = torch.zeros((b, s.tubes), dtype=torch.bool)
        masks: Masks = {m: mask.to(device) for m, mask in masks_from_visible(visible).items()}
        rgb = next(s for s in model.specs if s.name == "rgb")
        err = _l1(model(inputs, masks)["rgb"], targets["rgb"])
        sums.add(key, err, 1.0 - masks["rgb"].visible_tokens(rgb.steps).float())
