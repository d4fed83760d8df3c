"""A resumable training loop for any of the project's models: Muon + AdamW with OneCycle, gradient clipping, EMA,
bf16 on CUDA, DDP under `torchrun`, and a checkpoint a killed run resumes from to the same weights.

The model-specific part is one function, `step_loss(net, batch, step, autocast) -> scalar loss`: it moves the
batch to the device, prepares it (resize, augmentation seeded by the step), runs the forward pass inside
`autocast()` and returns the loss (computed in float32). Everything else is here:

Resuming: every `checkpoint_every` steps the whole state (model, EMA, optimizers, schedulers, step, the loss
history) is saved atomically to `<resume_dir>/checkpoint.pt`, tagged with a key of everything that defines the
run (config, data manifests, steps, seed, batch size). A new run with the same key continues from it; another key
starts afresh. The data order is a function of (seed, epoch) and a resumed epoch skips the batches already done,
so a killed and resumed run takes the same steps as an uninterrupted one (`StepSampler`).

Precision: bf16 autocast when the config asks for `bf16-mixed` and the device is CUDA with bf16 support; float32
otherwise (on CPU bf16 autocast is slower than float32). DDP: under `torchrun` (WORLD_SIZE > 1) each rank trains
on its share of every epoch (nccl on CUDA, gloo on CPU); rank 0 saves the checkpoints.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Protocol

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset, Sampler

from models.optim import EMA, build_optimizers
from pipeline.errors import OctoError

CHECKPOINT = "checkpoint.pt"


class TrainSettings(Protocol):
    """What the loop reads of a model's configuration (a frozen dataclass: it is hashed into the run key)."""

    lr: float
    weight_decay: float
    pct_start: float
    ema_decay: float
    grad_clip: float
    precision: str


StepLoss = Callable[[nn.Module, Any, int, Callable[[], AbstractContextManager[Any]]], Tensor]


@dataclass(frozen=True)
class Run:
    """What defines a training run (its resume key): config, steps, batch size, seed, data manifest hashes."""

    config: Any  # a TrainSettings dataclass
    steps: int
    batch_size: int
    seed: int
    data_hashes: dict[str, str]
    checkpoint_every: int = field(default=100, compare=False)
    num_workers: int = field(default=0, compare=False)

    @property
    def key(self) -> str:
        doc = {"config": asdict(self.config), "steps": self.steps, "batch_size": self.batch_size,
               "seed": self.seed, "data": self.data_hashes}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


@dataclass
class TrainResult:
    """A finished (or stopped) run: the model with EMA weights copied in, the step reached, the per-step loss,
    the wall time (s) of the steps taken here, the step it resumed from, and this process's DDP rank (0 alone)."""

    model: nn.Module
    step: int
    losses: list[float]
    seconds: float
    resumed_from: int
    rank: int = 0


def select_device(name: str, label: str) -> torch.device:
    """`auto` (CUDA when torch sees one, else the CPU), `cpu` or `cuda` (an OctoError naming `label` without one)."""
    if name == "cuda" and not torch.cuda.is_available():
        raise OctoError(f"{label}: device cuda was asked for but torch sees no CUDA device; use auto or cpu")
    return torch.device("cuda" if name == "cuda" or (name == "auto" and torch.cuda.is_available()) else "cpu")


def rank() -> int:
    """This process's DDP rank (0 when not distributed)."""
    return dist.get_rank() if dist.is_available() and dist.is_initialized() else 0


def init_distributed(device: torch.device) -> bool:
    """Join the torchrun process group when WORLD_SIZE > 1 (True when distributed)."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or dist.is_initialized():
        return dist.is_initialized()
    dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return True


class StepSampler(Sampler[int]):
    """An endless index stream: epoch e is the permutation seeded by (seed, e) (this rank's share under DDP),
    cut to whole batches; it starts at batch `skip` of epoch `epoch0` (where a resumed run left off)."""

    def __init__(self, n: int, batch: int, seed: int, epoch0: int, skip: int, rank: int = 0, world: int = 1) -> None:
        self.n, self.batch, self.seed, self.epoch0, self.skip = n, batch, seed, epoch0, skip
        self.rank, self.world = rank, world
        self.per_epoch = (n // world) // batch

    def __iter__(self) -> Iterator[int]:
        epoch, start = self.epoch0, self.skip * self.batch
        while True:
            order = torch.randperm(self.n, generator=torch.Generator().manual_seed(self.seed * 1_000_003 + epoch))
            share = order[self.rank::self.world].tolist()[: self.per_epoch * self.batch]
            yield from share[start:]
            epoch, start = epoch + 1, 0


def _save(path: Path, state: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    torch.save(state, tmp)
    os.replace(tmp, path)


def train(model: nn.Module, data: Dataset[Any], run: Run, device: torch.device, resume_dir: Path,
          step_loss: StepLoss, until_step: int | None = None, label: str = "train",
          collate_fn: Callable[[list[Any]], Any] | None = None) -> TrainResult:
    """Train `model` on `data` for `run.steps` steps (or up to `until_step`, leaving the resume checkpoint as a
    killed run would); `label` names the stage in errors. See the module docstring."""
    config = run.config
    distributed = init_distributed(device)
    torch.manual_seed(run.seed)
    model.to(device)
    optimizers, schedulers = build_optimizers(model, config.lr, config.weight_decay, run.steps, config.pct_start)
    ema = EMA(model, config.ema_decay)
    step, losses, resumed_from = 0, [], 0
    checkpoint = resume_dir / CHECKPOINT
    if checkpoint.is_file():
        state = torch.load(checkpoint, map_location=device, weights_only=False)
        if state.get("key") == run.key:
            model.load_state_dict(state["model"])
            ema.load_state_dict(state["ema"])
            for opt, s in zip(optimizers, state["optimizers"], strict=True):
                opt.load_state_dict(s)
            for sch, s in zip(schedulers, state["schedulers"], strict=True):
                sch.load_state_dict(s)
            step, losses, resumed_from = int(state["step"]), list(state["losses"]), int(state["step"])
    net: nn.Module = nn.parallel.DistributedDataParallel(model) if distributed else model
    bf16 = config.precision == "bf16-mixed" and device.type == "cuda" and torch.cuda.is_bf16_supported()
    autocast = partial(torch.autocast, device.type, dtype=torch.bfloat16, enabled=bf16)
    world = dist.get_world_size() if distributed else 1
    n_items = len(data)  # type: ignore[arg-type]
    if n_items // world < run.batch_size:
        raise OctoError(f"{label}: {n_items} training items for {world} rank(s) at batch size "
                        f"{run.batch_size}; lower batch_size or add sequences")
    sampler = StepSampler(n_items, run.batch_size, run.seed, 0, 0, rank(), world)
    sampler.epoch0, sampler.skip = divmod(step, sampler.per_epoch)
    loader = DataLoader(data, batch_size=run.batch_size, sampler=sampler, num_workers=run.num_workers,
                        persistent_workers=run.num_workers > 0, collate_fn=collate_fn)
    stop = run.steps if until_step is None else min(run.steps, until_step)
    resume_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    net.train()
    batches = iter(loader)
    while step < stop:
        loss = step_loss(net, next(batches), step, autocast)
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        for opt in optimizers:
            opt.step()
        for sch in schedulers:
            sch.step()
        ema.update(model)
        losses.append(float(loss.detach()))
        step += 1
        if rank() == 0 and (step % run.checkpoint_every == 0 or step == stop):
            _save(checkpoint, {"key": run.key, "step": step, "losses": losses, "model": model.state_dict(),
                               "ema": ema.state_dict(), "optimizers": [o.state_dict() for o in optimizers],
                               "schedulers": [s.state_dict() for s in schedulers]})
    del batches
    seconds = time.perf_counter() - t0
    this_rank = rank()
    if distributed:
        dist.destroy_process_group()
    ema.copy_to(model)
    model.eval()
    return TrainResult(model, step, losses, seconds, resumed_from, this_rank)
