"""MAE training throughput per variant and preset size, with parameter counts and encoder FLOPs.

Per variant (late fusion, early fusion, RGB-only image and video MAEs) and preset: one training step as
`octo train-mae` takes it (masks drawn, forward, L1 loss, backward, gradient clip, Muon + AdamW step) on synthetic
inputs of the preset's shapes, timed as the median of `--steps` steps after one warm-up step, in interleaved rounds
(every variant once per round, so a host's slow spell costs them alike); peak RSS of the process after each size;
encoder FLOPs of one window with every token visible (inference) and with the mean training mask, counted on the
meta device (`models.mae_cost`). The paper preset on a CPU takes seconds a step: `--paper-steps 0` (the default)
reports only its counts and FLOPs.

    python bench/bench_mae.py --threads 1 --steps 10
    python bench/bench_mae.py --threads 2 --paper-steps 2 --paper-batch 1
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from models.mae import MaskedAutoencoder
from models.mae_cost import encoder_flops, parameter_counts
from models.mae_presets import ARCHITECTURES, mae_preset
from models.optim import build_optimizers

BATCH = {"tiny": 8, "paper": 64}


class Stepper:
    """One variant's model, optimizers and synthetic batch; `step()` takes one timed training step."""

    def __init__(self, architecture: str, preset: str, batch: int) -> None:
        torch.manual_seed(0)
        self.model = MaskedAutoencoder(mae_preset(architecture, preset))  # type: ignore[arg-type]
        self.optimizers, self.schedulers = build_optimizers(self.model, 1e-3, 0.05, 10_000, 0.1)
        specs = self.model.specs
        self.x = {s.name: torch.randn(batch, *s.input_shape) for s in specs}
        self.y = {s.name: torch.rand(batch, s.tokens, 5) * 2 - 1 for s in specs}
        self.generator = torch.Generator().manual_seed(0)
        self.batch = batch

    def step(self) -> float:
        t0 = time.perf_counter()
        masks = self.model.sample_masks(self.batch, self.generator)
        loss = self.model.loss(self.x, self.y, masks)["loss"]
        for opt in self.optimizers:
            opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
        for opt in self.optimizers:
            opt.step()
        return time.perf_counter() - t0


def _on_meta(architecture: str, preset: str) -> MaskedAutoencoder:
    with torch.device("meta"):
        return MaskedAutoencoder(mae_preset(architecture, preset))  # type: ignore[arg-type]


def _host() -> str:
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    return f"{cpu}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}, torch {torch.__version__}"


def bench(preset: str, steps: int, batch: int) -> list[str]:
    steppers = {a: Stepper(a, preset, batch) for a in ARCHITECTURES}
    times: dict[str, list[float]] = {a: [] for a in ARCHITECTURES}
    for s in steppers.values():
        s.step()  # warm-up
    for _ in range(steps):
        for a, s in steppers.items():
            times[a].append(s.step())
    rows = []
    for a, s in steppers.items():
        counts = parameter_counts(s.model)
        meta = _on_meta(a, preset)
        full = encoder_flops(meta, 1)
        trained = encoder_flops(meta, 1, s.model.sample_masks(1, torch.Generator().manual_seed(1)))
        med = statistics.median(times[a])
        rows.append(f"| {a} | {preset} | {batch} | {1 / med:.2f} | {batch / med:.1f} | {med * 1e3:.0f} | "
                    f"{counts['encoder_blocks'] / 1e6:.2f} | {counts['total'] / 1e6:.2f} | {full / 1e9:.2f} | "
                    f"{trained / 1e9:.2f} |")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rows.append(f"| (peak RSS after {preset}: {rss:.0f} MB) | | | | | | | | | |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=10, help="timed steps per variant (tiny)")
    ap.add_argument("--paper-steps", type=int, default=0, help="timed steps per variant at the paper size (0: none)")
    ap.add_argument("--paper-batch", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"host: {_host()}; threads {args.threads}\n")
    print("| variant | preset | batch | steps/s | windows/s | ms/step | encoder blocks M | total M | "
          "encoder GFLOPs (all visible) | encoder GFLOPs (a training mask) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row in bench("tiny", args.steps, BATCH["tiny"]):
        print(row, flush=True)
    if args.paper_steps:
        for row in bench("paper", args.paper_steps, args.paper_batch):
            print(row, flush=True)
    else:
        for a in ARCHITECTURES:
            meta = _on_meta(a, "paper")
            counts = parameter_counts(meta)
            print(f"| {a} | paper | - | - | - | - | {counts['encoder_blocks'] / 1e6:.2f} | "
                  f"{counts['total'] / 1e6:.2f} | {encoder_flops(meta, 1) / 1e9:.1f} | - |")


if __name__ == "__main__":
    main()
