"""`octo train-mae`: pretrain one MAE variant (`params.variant`) on the params' sequences and score it.

Data: the `train_splits` windows of `sequences` with their token targets (`stages.tokens`), inputs scaled with the
training windows' statistics (`stages.windows.api.input_statistics`); held out: every window of
`held_out_sequences`, or, with none, the `eval_splits` windows of `sequences` (`stages.train_mae.data`).
Model: `models.mae_presets.mae_preset` of the variant's architecture at `preset`. Training: `models.training.train`
(Muon for 2-D hidden weights + AdamW, lr 1e-3 OneCycle pct_start 0.1, gradient clip 1.0, EMA 0.999, bf16 autocast
on CUDA only, DDP under torchrun, resumable from `<out>.resume/` with the same run key); the masks of step k are
drawn from a generator seeded by (seed, k, rank), so a resumed run draws the ones an uninterrupted run would.
Scoring: `stages.train_mae.evaluate`. Output `data/mae/<variant>/`: `model/mae.pt` (EMA weights, config, data and
tokenizer hashes, metrics), `metrics/metrics.json`, the manifest (qa.accuracy = the held-out metrics).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from models.mae import MAEConfig, MaskedAutoencoder
from models.mae_loss import mae_loss
from models.mae_presets import mae_preset
from models.presets import Modality
from models.training import Run, StepLoss, rank, select_device, train
from pipeline.config import to_jsonable
from pipeline.errors import OctoError
from pipeline.shards import ShardWriter, input_hash
from pipeline.stage_contract import StageInputs
from stages.tokens.api import open_tokens, tokenizer_hashes
from stages.train_mae.data import MaeWindows
from stages.train_mae.evaluate import evaluate, median_codes
from stages.train_mae.params import VARIANTS, TrainMaeParams, check_params
from stages.windows.api import Stats, input_statistics

STAGE_NAME = "train_mae"
LOSS_MEAN_STEPS = 20  # train_loss_first / _last: means over this many steps
BATCH = {"tiny": 8, "paper": 64}


@dataclass(frozen=True)
class MaeRunConfig:
    """What a run trains (hashed into its resume key): the architecture config and the optimiser settings."""

    mae: MAEConfig
    lr: float
    weight_decay: float
    grad_clip: float
    pct_start: float = 0.1
    ema_decay: float = 0.999
    precision: str = "bf16-mixed"


def sequence_dirs(data: Path, sequences: tuple[str, ...], output: str) -> list[Path]:
    """`<data>/<sequence>/<output>` of each sequence (an OctoError naming the missing ones and the fix)."""
    dirs = [data / s / output for s in sequences]
    missing = [str(d) for d in dirs if not d.is_dir()]
    if missing:
        raise OctoError(f"train_mae: no {output} output at {missing}; run `octo {output} data/<sequence>` first "
                        "(or `dvc repro`)")
    return dirs


def mae_config(p: TrainMaeParams) -> MAEConfig:
    """The architecture of the params' variant and preset."""
    return mae_preset(VARIANTS[p.variant], p.preset, cross_depth=p.cross_depth or None,  # type: ignore[arg-type]
                      full_attention=p.full_attention)


def _tokenizer_hashes(tokens_dirs: list[Path]) -> dict[str, str]:
    """The tokenizers every sequence's tokens came from (an OctoError when sequences disagree)."""
    hashes = [tokenizer_hashes(open_tokens(t)) for t in tokens_dirs]
    if any(h != hashes[0] for h in hashes):
        raise OctoError(f"train_mae: the token targets of {[str(t) for t in tokens_dirs]} come from different "
                        "tokenizers; rerun `octo tokens` on every sequence (or `dvc repro`)")
    return hashes[0]


def mae_step_loss(model: MaskedAutoencoder, seed: int, device: torch.device) -> StepLoss:
    """The training step's loss for `models.training.train`: step k's masks come from a generator seeded by
    (seed, k, rank), so a resumed run draws what an uninterrupted one would."""

    def step_loss(net: nn.Module, item: Any, step: int, autocast: Callable[[], AbstractContextManager[Any]]) -> Tensor:
        x = {m: v.to(device) for m, v in item["inputs"].items()}
        y = {m: v.to(device) for m, v in item["targets"].items()}
        generator = torch.Generator().manual_seed(seed * 1_000_003 + step * 101 + rank())
        masks = model.sample_masks(next(iter(y.values())).shape[0], generator, device)
        with autocast():
            preds = net(x, masks)
        return mae_loss({m: v.float() for m, v in preds.items()}, y, masks, model.specs)["loss"]

    return step_loss


def run(params: TrainMaeParams, inputs: StageInputs, out: Path) -> int:
    """Run the stage (see the module docstring). Returns 0."""
    p = params
    check_params(p)
    if p.threads:
        torch.set_num_threads(p.threads)
    data, tokens_root = Path(inputs["data"]), Path(inputs["tokens"])  # type: ignore[arg-type]
    train_w = sequence_dirs(data, p.sequences, "windows")
    train_t = sequence_dirs(tokens_root, p.sequences, "tokens")
    held_seqs = p.held_out_sequences or p.sequences
    held_w = sequence_dirs(data, held_seqs, "windows")
    held_t = sequence_dirs(tokens_root, held_seqs, "tokens")
    held_splits = ("train", "val", "test") if p.held_out_sequences else p.eval_splits
    tok_hashes = _tokenizer_hashes(train_t + held_t)
    config = mae_config(p)
    stats: dict[Modality, Stats | None] = {s.name: input_statistics(train_w, s.name, p.train_splits[0])
                                           for s in config.modalities}
    train_data = MaeWindows(train_w, train_t, p.train_splits, config.modalities, stats, p.preset)
    held_out = MaeWindows(held_w, held_t, held_splits, config.modalities, stats, p.preset)
    if len(held_out) == 0:
        raise OctoError(f"train_mae: no held-out windows ({held_splits} of {list(held_seqs)}); list "
                        "held_out_sequences or use sequences long enough to have val/test blocks")
    batch = p.batch_size or BATCH[p.preset]
    data_hashes = {str(d): input_hash(d) for d in train_w + train_t}
    run_config = MaeRunConfig(config, p.lr, p.weight_decay, p.grad_clip)
    spec = Run(run_config, p.steps, batch, p.seed, data_hashes, p.checkpoint_every, p.num_workers)
    device = select_device(p.device, "train_mae")
    torch.manual_seed(p.seed)
    model = MaskedAutoencoder(config)

    resume_dir = out.with_name(f".{out.name}.resume")
    result = train(model, train_data, spec, device, resume_dir, mae_step_loss(model, p.seed, device),
                   label="train_mae")
    if result.rank != 0:
        return 0  # rank 0 scores and writes
    metrics = evaluate(result.model, held_out, median_codes(train_data), device, batch,  # type: ignore[arg-type]
                       p.eval_masks)
    n_params = sum(t.numel() for t in result.model.parameters())
    n_encoder = sum(t.numel() for t in model.encoder.parameters())
    metrics.update(steps=result.step, resumed_from_step=result.resumed_from, train_items=len(train_data),
                   held_out_items=len(held_out), held_out_split="by sequence" if p.held_out_sequences else "by time",
                   train_loss_first=float(np.mean(result.losses[:LOSS_MEAN_STEPS])),
                   train_loss_last=float(np.mean(result.losses[-LOSS_MEAN_STEPS:])),
                   steps_per_s=(result.step - result.resumed_from) / max(result.seconds, 1e-9),
                   parameters=n_params, encoder_parameters=n_encoder)
    inputs_used = {**{f"windows_{d.parent.name}": d for d in train_w + held_w},
                   **{f"tokens_{d.parent.name}": d for d in train_t + held_t}}
    with ShardWriter(out, STAGE_NAME, to_jsonable(p), inputs_used) as writer:
        checkpoint = {"state_dict": result.model.state_dict(), "config": asdict(config), "variant": p.variant,
                      "preset": p.preset, "data": data_hashes, "tokenizers": tok_hashes, "metrics": metrics,
                      "input_stats": {m: None if s is None else [s[0].tolist(), s[1].tolist()]
                                      for m, s in stats.items()}}
        torch.save(checkpoint, writer.add_file("model", "mae.pt", kind="torch"))
        writer.add_file("metrics", "metrics.json").write_text(json.dumps(to_jsonable(metrics), indent=2,
                                                                         sort_keys=True))
        writer.set_info("model", variant=p.variant, architecture=config.name, parameters=n_params,
                        encoder_parameters=n_encoder, tokenizers=tok_hashes)
        writer.qa["accuracy"] = {"held_out": {k: v for k, v in metrics.items() if isinstance(v, dict)}}
    shutil.rmtree(resume_dir, ignore_errors=True)
    return 0

