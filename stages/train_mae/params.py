"""Parameters of the MAE pretraining stage (`params.yaml: train_mae`), loaded strictly.

Light on purpose: the stage declaration (`stages.train_mae`) imports this module for the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pipeline.errors import ConfigError

VARIANTS = {"late": "late_fusion", "early": "early_fusion", "rgb_image": "rgb_image", "rgb_video": "rgb_video"}
_NO_CLI = {"cli": False}


@dataclass(frozen=True)
class TrainMaeParams:
    """Every tunable of `octo train-mae`.

    What: variant (the one to train: `--variant`: late fusion, early fusion, RGB-only image or video MAE);
        variants (the DVC stage trains one model per entry); preset (`models.mae_presets`: `tiny` for CPU, `paper`
        the paper's table); cross_depth (late fusion's cross-modal depth, 0 = the preset's: 3; the latency
        comparison uses 4); full_attention (late fusion with temporal attention over all of a modality's tokens).
    Data: sequences (training: their `train_splits` windows); held_out_sequences (scored on all their windows:
        the split by sequence); without held-out sequences, the `eval_splits` windows of `sequences` are scored
        (the split by time blocks, e.g. the mini sequence alone).
    Training: steps; batch_size (0 = 8 for tiny, 64 for paper); seed; lr (peak, OneCycle pct_start 0.1);
        weight_decay; grad_clip; num_workers; threads (torch CPU threads, 0 = torch's default); device (`auto` =
        CUDA when available); checkpoint_every (steps between resumable checkpoints).
    Evaluation: eval_masks (mask draws per held-out window, from a fixed seed).
    """

    variant: Literal["", "late", "early", "rgb_image", "rgb_video"] = ""
    variants: tuple[str, ...] = field(default=("late", "early", "rgb_image", "rgb_video"), metadata=_NO_CLI)
    sequences: tuple[str, ...] = field(default=(), metadata=_NO_CLI)
    held_out_sequences: tuple[str, ...] = field(default=(), metadata=_NO_CLI)
    train_splits: tuple[str, ...] = field(default=("train",), metadata=_NO_CLI)
    eval_splits: tuple[str, ...] = field(default=("val", "test"), metadata=_NO_CLI)
    preset: Literal["tiny", "paper"] = "tiny"
    cross_depth: int = 0
    full_attention: bool = False
    steps: int = 300
    batch_size: int = 0
    seed: int = 0
    lr: float = 1e-3
    weight_decay: float = 0.05
    grad_clip: float = 1.0
    num_workers: int = 0
    threads: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    checkpoint_every: int = 100
    eval_masks: int = 4


def check_params(p: TrainMaeParams) -> None:
    """A ConfigError naming the key for values the stage cannot use."""
    where = "params.yaml: train_mae"
    if not p.variant:
        raise ConfigError(f"octo train-mae: give --variant (one of {list(VARIANTS)})")
    bad = sorted(set(p.variants) - set(VARIANTS))
    if bad:
        raise ConfigError(f"{where}.variants has unknown entries {bad}; known: {list(VARIANTS)}")
    if not p.sequences:
        raise ConfigError(f"{where}.sequences is empty: list the sequences whose windows to train on")
    overlap = sorted(set(p.sequences) & set(p.held_out_sequences))
    if overlap:
        raise ConfigError(f"{where}: {overlap} are both training and held-out sequences; the split is by sequence")
    for key in ("steps", "batch_size", "num_workers", "threads", "cross_depth"):
        if getattr(p, key) < 0:
            raise ConfigError(f"{where}.{key} must be >= 0, got {getattr(p, key)}")
    if p.steps <= 10 or p.checkpoint_every <= 0 or p.eval_masks <= 0:
        raise ConfigError(f"{where}: steps must be > 10 (OneCycle's warm-up is 10 % of them), checkpoint_every and "
                          f"eval_masks > 0; got {p.steps}, {p.checkpoint_every}, {p.eval_masks}")
    if not (p.lr > 0 and p.grad_clip > 0 and p.weight_decay >= 0):
        raise ConfigError(f"{where}: lr and grad_clip must be > 0 and weight_decay >= 0")
