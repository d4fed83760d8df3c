"""Windows data loader and tiny tokenizer training throughput on this machine.

Input: a windows output (`--windows`, default data/mini/windows: `make run` builds it).

Table 1, data loader: for each modality, `FrameDataset` items/s through a torch DataLoader (batch 8, shuffled)
with 0 and 2 worker processes, against the peer "numpy in memory" (the same frames read once with `np.load` into
RAM, then indexed: the fastest a loader can be, at the cost of holding every shard) on the same items; ratio =
ours / peer; peak MiB = this process's peak RSS growth while iterating (the memory-mapped loader holds one window,
the peer every frame of the split).

Table 2, training: steps/s of one full training step (forward, loss, backward, gradient clip, Muon + AdamW step,
OneCycle step, EMA update) of each modality's `tiny` tokenizer at batch 8 on a fixed batch from the windows,
`--steps` timed steps after 5 warm-up steps, torch threads = `--threads`; samples/s = steps/s x 8; the parameter
count. The peer is the same model's forward + backward alone (no optimizer, no EMA): ratio = full step / peer
time shows the optimizer's share.

Usage: .venv/bin/python bench/bench_tokenizers.py [--windows data/mini/windows] [--steps 30] [--threads 2]
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from models.losses import reconstruction_loss  # noqa: E402
from models.optim import EMA, build_optimizers  # noqa: E402
from models.presets import MODALITIES, build_tokenizer, preset  # noqa: E402
from stages.train_tokenizer.trainer import fit_input  # noqa: E402
from stages.windows.api import FRAME_ARRAY, FrameDataset, input_statistics, model_input  # noqa: E402
from stages.windows.layout import SAMPLES_STREAM, shard_dir  # noqa: E402

BATCH = 8


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def loader_rate(ds: FrameDataset, workers: int, epochs: int) -> float:
    """Items/s of a shuffled DataLoader over `ds` for `epochs` passes (worker start-up included)."""
    loader = torch.utils.data.DataLoader(ds, batch_size=BATCH, shuffle=True, num_workers=workers,
                                         persistent_workers=workers > 0)
    t0, n = time.perf_counter(), 0
    for _ in range(epochs):
        for x, _ in loader:
            n += x.shape[0]
    return n / (time.perf_counter() - t0)


def numpy_peer_rate(ds: FrameDataset, epochs: int) -> float:
    """Items/s of the same items from arrays loaded whole into memory (np.load without mmap), same transform."""
    shards = ds.arrays.outputs
    loaded: dict[tuple[int, int], np.ndarray] = {}
    for output, shard, _, _, _, _ in ds.items:
        if (output, shard) not in loaded:
            path = shards[output].file(SAMPLES_STREAM, f"{shard_dir(shard)}/{FRAME_ARRAY[ds.modality]}.npy")
            loaded[(output, shard)] = np.load(path)
    t0, n = time.perf_counter(), 0
    rng = np.random.default_rng(0)
    for _ in range(epochs):
        for i in rng.permutation(len(ds.items)):
            output, shard, index, slot, _, _ = ds.items[i]
            a = loaded[(output, shard)][index]
            model_input(ds.modality, a if slot < 0 else a[slot], ds.stats)
            n += 1
    return n / (time.perf_counter() - t0)


def train_rates(modality: str, batch: torch.Tensor, steps: int) -> tuple[float, float, int]:
    """(full training steps/s, forward+backward steps/s, parameters) of the tiny tokenizer on `batch`."""
    config = preset(modality, "tiny")  # type: ignore[arg-type]
    torch.manual_seed(0)
    model = build_tokenizer(config)
    optimizers, schedulers = build_optimizers(model, config.lr, config.weight_decay, steps + 10, config.pct_start)
    ema = EMA(model, config.ema_decay)
    x = fit_input(batch, config)

    def step(full: bool) -> None:
        loss, _ = reconstruction_loss(config.modality, model(x)[0], x)
        for opt in optimizers:
            opt.zero_grad(set_to_none=True)
        loss.backward()
        if full:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            for opt in optimizers:
                opt.step()
            for sch in schedulers:
                sch.step()
            ema.update(model)

    rates = []
    for full in (True, False):
        for _ in range(5):
            step(full)
        t0 = time.perf_counter()
        for _ in range(steps):
            step(full)
        rates.append(steps / (time.perf_counter() - t0))
    return rates[0], rates[1], sum(p.numel() for p in model.parameters())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--windows", type=Path, default=ROOT / "data" / "mini" / "windows")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=3, help="loader passes over the training frames")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    dirs = [a.windows]
    print(f"windows: {a.windows}; torch {torch.__version__}, {a.threads} threads, batch {BATCH}\n")
    print("| modality | items | workers 0 items/s | workers 2 items/s | numpy in memory items/s | ratio (w0 / peer) "
          "| peak RSS growth MiB (loader / peer) |")
    print("|---|---|---|---|---|---|---|")
    batches = {}
    for modality in MODALITIES:
        ds = FrameDataset(dirs, "train", modality, input_statistics(dirs, modality))  # type: ignore[arg-type]
        base = _rss_mib()
        w0 = loader_rate(ds, 0, a.epochs)
        w2 = loader_rate(ds, 2, a.epochs)
        mid = _rss_mib()
        peer = numpy_peer_rate(ds, a.epochs)
        print(f"| {modality} | {len(ds)} | {w0:.0f} | {w2:.0f} | {peer:.0f} | {w0 / peer:.2f} | "
              f"{mid - base:.0f} / {_rss_mib() - mid:.0f} |")
        batches[modality] = torch.stack([ds[i % len(ds)][0] for i in range(BATCH)])
    print("\n| tiny tokenizer | parameters | train steps/s | samples/s | fwd+bwd steps/s (peer) | step / peer time |")
    print("|---|---|---|---|---|---|")
    for modality in MODALITIES:
        full, fwd_bwd, n_params = train_rates(modality, batches[modality], a.steps)
        print(f"| {modality} | {n_params:,} | {full:.1f} | {full * BATCH:.0f} | {fwd_bwd:.1f} | "
              f"{fwd_bwd / full:.2f} |")


if __name__ == "__main__":
    main()
