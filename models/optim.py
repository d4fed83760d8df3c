"""Optimizers of the tokenizers: Muon for hidden weight matrices, AdamW for the rest, OneCycle schedules, and EMA.

Split rule (`split_parameters`): the weight of every `nn.Linear` goes to Muon, except Linears named in the model's
``adamw_linears`` attribute (module paths relative to the model, e.g. the projections into and out of the FSQ
latent). Everything else goes to AdamW: conv weights (torch 2.13's Muon rejects ndim != 2), biases, norm gains,
learned queries. AdamW applies weight decay to tensors with ndim >= 2 only (not to biases, gains or vectors).
Muon uses ``adjust_lr_fn="match_rms_adamw"`` so both optimizers share the paper's AdamW-scale learning rate.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch
from torch import Tensor, nn
from torch.optim import AdamW, Muon, Optimizer
from torch.optim.lr_scheduler import LRScheduler, OneCycleLR


def _is_under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def split_parameters(model: nn.Module) -> tuple[list[Tensor], list[Tensor]]:
    """Trainable parameters as (muon: 2-D hidden Linear weights, adamw: everything else); each exactly once."""
    adamw_linears = tuple(getattr(model, "adamw_linears", ()))
    muon_ids: set[int] = set()
    muon: list[Tensor] = []
    for name, module in model.named_modules():
        if isinstance(module, nn.Linear) and not _is_under(name, adamw_linears):
            weight = module.weight
            if weight.requires_grad and id(weight) not in muon_ids:
                muon_ids.add(id(weight))
                muon.append(weight)
    trainable = [p for p in model.parameters() if p.requires_grad]
    adamw: list[Tensor] = [p for p in trainable if id(p) not in muon_ids]
    assert len(muon) + len(adamw) == len(trainable), "a parameter landed in both or neither optimizer group"
    assert all(p.ndim == 2 for p in muon), "Muon only takes 2-D matrices"
    return muon, adamw


def build_optimizers(
    model: nn.Module, lr: float, weight_decay: float, total_steps: int, pct_start: float = 0.1
) -> tuple[list[Optimizer], list[LRScheduler]]:
    """Muon + AdamW over `split_parameters(model)`, one OneCycleLR (max_lr=lr, cycle_momentum=False) each.

    Step every optimizer and then every scheduler once per training step; `total_steps` is the number of steps and
    must give the warm-up more than one step (total_steps * pct_start > 1).
    """
    if total_steps * pct_start <= 1:
        raise ValueError(f"OneCycleLR needs total_steps * pct_start > 1, got {total_steps} * {pct_start}")
    muon_params, adamw_params = split_parameters(model)
    optimizers: list[Optimizer] = []
    if muon_params:
        optimizers.append(Muon(muon_params, lr=lr, weight_decay=weight_decay, adjust_lr_fn="match_rms_adamw"))
    decay = [p for p in adamw_params if p.ndim >= 2]
    no_decay = [p for p in adamw_params if p.ndim < 2]
    groups = [
        g
        for g in ({"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0})
        if g["params"]
    ]
    if groups:
        optimizers.append(AdamW(groups, lr=lr))
    schedulers: list[LRScheduler] = [
        OneCycleLR(opt, max_lr=lr, total_steps=total_steps, pct_start=pct_start, cycle_momentum=False)
        for opt in optimizers
    ]
    return optimizers, schedulers


class EMA:
    """Exponential moving average of a model's state: shadow = d * shadow + (1 - d) * current, with the warm-up
    d = min(decay, (1 + n) / (10 + n)) after n updates (as TensorFlow's and timm's EMA): without it a short run
    (the tiny preset's few hundred steps at decay 0.999) would average mostly the random initial weights.

    Floating-point entries of the state dict (parameters and persistent buffers) are averaged; integer buffers are
    copied. The shadow lives on the model's device in the model's dtypes.
    """

    def __init__(self, model: nn.Module, decay: float = 0.999) -> None:
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"EMA decay must be in [0, 1), got {decay}")
        self.decay = decay
        self.num_updates = 0
        self.shadow: dict[str, Tensor] = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Fold the model's current state into the average (call after each optimizer step)."""
        decay = min(self.decay, (1 + self.num_updates) / (10 + self.num_updates))
        for key, value in model.state_dict().items():
            shadow = self.shadow[key]
            if shadow.is_floating_point():
                shadow.lerp_(value.detach().to(shadow.dtype), 1.0 - decay)
            else:
                shadow.copy_(value)
        self.num_updates += 1

    def copy_to(self, model: nn.Module) -> None:
        """Load the averaged state into `model` (for evaluation or export)."""
        model.load_state_dict(self.shadow)

    @contextmanager
    def averaged(self, model: nn.Module) -> Iterator[nn.Module]:
        """Temporarily swap the averaged state into `model`; the training state is restored on exit."""
        backup = {k: v.detach().clone() for k, v in model.state_dict().items()}
        self.copy_to(model)
        try:
            yield model
        finally:
            model.load_state_dict(backup)

    def state_dict(self) -> dict[str, Any]:
        return {"decay": self.decay, "num_updates": self.num_updates, "shadow": dict(self.shadow)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["shadow"].keys() != self.shadow.keys():
            raise ValueError("EMA state does not match the model's state-dict keys")
        self.decay, self.num_updates = float(state["decay"]), int(state["num_updates"])
        for key, value in state["shadow"].items():
            self.shadow[key].copy_(value)
