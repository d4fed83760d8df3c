"""Parameters of the tokenizer training stage (`params.yaml: train_tokenizer`), loaded strictly.

Light on purpose: the stage declaration (`stages.train_tokenizer`) imports this module for the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pipeline.errors import ConfigError

MODALITY_NAMES = ("rgb", "events", "lidar", "imu")
_NO_CLI = {"cli": False}


@dataclass(frozen=True)
class TrainTokenizerParams:
    """Every tunable of `octo train-tokenizer`.

    What: modality (the one to train: `--modality`); modalities (the DVC stage trains one tokenizer per entry);
        sequences (whose windows are the data: `<data>/<sequence>/windows`); preset (`models.presets`: `tiny`
        for CPU, `paper` the paper's table).
    Training: steps (0 = the preset's epochs over the training frames); batch_size (0 = the preset's); seed;
        num_workers (DataLoader worker processes); threads (torch CPU threads, 0 = torch's default); device
        (`auto` = CUDA when available); checkpoint_every (steps between resumable checkpoints).
    Evaluation: eval_splits (held-out splits the reconstruction is scored on; tokenizers do no model selection,
        so both val and test are held out); figure (a QA figure of held-out reconstructions).
    """

    modality: Literal["", "rgb", "events", "lidar", "imu"] = ""
    modalities: tuple[str, ...] = field(default=MODALITY_NAMES, metadata=_NO_CLI)
    sequences: tuple[str, ...] = field(default=(), metadata=_NO_CLI)
    preset: Literal["tiny", "paper"] = "tiny"
    steps: int = 0
    batch_size: int = 0
    seed: int = 0
    num_workers: int = 2
    threads: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    checkpoint_every: int = 100
    eval_splits: tuple[str, ...] = field(default=("val", "test"), metadata=_NO_CLI)
    figure: bool = True


def check_params(p: TrainTokenizerParams) -> None:
    """A ConfigError naming the key for values the stage cannot use."""
    where = "params.yaml: train_tokenizer"
    if not p.modality:
        raise ConfigError(f"octo train-tokenizer: give --modality (one of {list(MODALITY_NAMES)})")
    bad = sorted(set(p.modalities) - set(MODALITY_NAMES))
    if bad:
        raise ConfigError(f"{where}.modalities has unknown entries {bad}; known: {list(MODALITY_NAMES)}")
    if not p.sequences:
        raise ConfigError(f"{where}.sequences is empty: list the sequences whose windows to train on")
    for key in ("steps", "batch_size", "num_workers", "threads"):
        if getattr(p, key) < 0:
            raise ConfigError(f"{where}.{key} must be >= 0, got {getattr(p, key)}")
    if p.checkpoint_every <= 0:
        raise ConfigError(f"{where}.checkpoint_every must be > 0, got {p.checkpoint_every}")
