"""`octo train-tokenizer DATA_DIR --modality M` (`run`): train one modality's FSQ tokenizer on the windows of the
params' sequences, score it on their held-out windows, write the checkpoint.

Data: `FrameDataset` (`stages.windows.api`) over `<data>/<sequence>/windows` of every listed sequence: the
distinct frames of the training split (IMU: windows), resized to the preset's input (`trainer.fit_input`); the
events and IMU scaled with the training split's statistics (`input_statistics`, stored in the checkpoint).
Training: `trainer.train` (resumable: the checkpoint of an interrupted run lies in `<out>.resume/` beside the
output until the run completes). Scoring: `evaluate.evaluate` on the `eval_splits` windows.

Output: `model/tokenizer.pt` (EMA weights, the preset's config, the input statistics, the data manifests' hashes,
the metrics), `metrics/metrics.json`, a QA figure of held-out reconstructions; the manifest's `qa.accuracy` holds
the held-out loss against the baselines and the codebook usage; its inputs are the windows outputs (hashed).

Bad input policy: a missing windows output names the sequence and the command that makes it; too few training
frames for one batch is an `OctoError` naming batch_size.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models.presets import build_tokenizer, preset
from models.training import select_device
from pipeline.config import to_jsonable
from pipeline.errors import OctoError
from pipeline.shards import ShardWriter, input_hash
from pipeline.stage_contract import StageInputs
from stages.train_tokenizer.evaluate import evaluate
from stages.train_tokenizer.params import TrainTokenizerParams, check_params
from stages.train_tokenizer.qa_figure import write_reconstructions
from stages.train_tokenizer.trainer import Run, train
from stages.windows.api import FrameDataset, input_statistics

STAGE_NAME = "train_tokenizer"


LOSS_MEAN_STEPS = 20  # train_loss_first / _last: means over this many steps (one step's loss is one noisy batch)


def windows_dirs(data: Path, sequences: tuple[str, ...]) -> list[Path]:
    """`<data>/<sequence>/windows` of each sequence (an OctoError naming the missing ones and the fix)."""
    dirs = [data / s / "windows" for s in sequences]
    missing = [str(d) for d in dirs if not d.is_dir()]
    if missing:
        raise OctoError(f"train_tokenizer: no windows output at {missing}; run `octo windows data/<sequence>` first")
    return dirs


def run(params: TrainTokenizerParams, inputs: StageInputs, out: Path) -> int:
    """Run the stage (see the module docstring). Returns 0."""
    p = params
    check_params(p)
    if p.threads:
        torch.set_num_threads(p.threads)
    dirs = windows_dirs(Path(inputs["data"]), p.sequences)  # type: ignore[arg-type]
    config = preset(p.modality, p.preset)  # type: ignore[arg-type]
    if p.batch_size:
        config = replace(config, batch_size=p.batch_size)
    stats = input_statistics(dirs, p.modality)  # type: ignore[arg-type]
    train_data = FrameDataset(dirs, "train", p.modality, stats)  # type: ignore[arg-type]
    held_out = FrameDataset(dirs, list(p.eval_splits), p.modality, stats)  # type: ignore[arg-type]
    if len(held_out) == 0:
        raise OctoError(f"train_tokenizer: no {list(p.eval_splits)} windows in {[str(d) for d in dirs]}; check "
                        "windows.split_cycle")
    steps = p.steps or config.epochs * max(1, len(train_data) // config.batch_size)
    hashes = {str(d): input_hash(d) for d in dirs}
    run_spec = Run(config, steps, config.batch_size, p.seed, hashes, p.checkpoint_every, p.num_workers)
    device = select_device(p.device, "train_tokenizer")
    torch.manual_seed(p.seed)
    model = build_tokenizer(config)
    resume_dir = out.with_name(f".{out.name}.resume")
    result = train(model, train_data, run_spec, device, resume_dir)
    if result.rank != 0:
        return 0  # rank 0 scores and writes
    metrics = evaluate(result.model, config, held_out, train_data, device, config.batch_size)
    n_params = sum(t.numel() for t in result.model.parameters())
    metrics.update(steps=result.step, resumed_from_step=result.resumed_from, train_frames=len(train_data),
                   train_loss_first=float(np.mean(result.losses[:LOSS_MEAN_STEPS])),
                   train_loss_last=float(np.mean(result.losses[-LOSS_MEAN_STEPS:])),
                   steps_per_s=(result.step - result.resumed_from) / max(result.seconds, 1e-9), parameters=n_params)
    with ShardWriter(out, STAGE_NAME, to_jsonable(p), {str(d): d for d in dirs}) as writer:
        checkpoint: dict[str, Any] = {"state_dict": result.model.state_dict(), "config": asdict(config),
                                      "preset": p.preset, "data": hashes, "metrics": metrics,
                                      "input_mean": None if stats is None else stats[0].tolist(),
                                      "input_std": None if stats is None else stats[1].tolist()}
        torch.save(checkpoint, writer.add_file("model", "tokenizer.pt", kind="torch"))
        writer.add_file("metrics", "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True))
        writer.set_info("model", modality=p.modality, preset=p.preset, config=asdict(config), parameters=n_params)
        writer.qa["accuracy"] = {"held_out": {k: metrics[k] for k in ("model", "mean_frame", "previous_frame",
                                                                      "loss_over_mean_frame",
                                                                      "loss_over_zero_frame",
                                                                      "loss_over_previous_frame", "codebook")}}
        if p.figure:
            rel = "reconstructions.png"
            write_reconstructions(writer.add_file("qa", rel), result.model, config, held_out, device)
            writer.qa["figures"] = {"held-out reconstructions": f"qa/{rel}"}
    shutil.rmtree(resume_dir, ignore_errors=True)
    return 0
