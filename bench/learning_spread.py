"""The spread behind every learning bound of the test suite, over seeds and torch thread counts.

A bound on a trained model must hold on any CPU and at any thread count, so it is set from what this prints, not
from one run. Two parts (each runs its configurations one after another in this process, threads set per run):

- `overfit`: the overfit-one-batch runs of `tests/models` (RGB, events, LiDAR frame tokenizers and the IMU
  tokenizer): the metric's last/first ratio and last over the best constant, per seed (model init and batch);
- `tokenizers --data DIR --sequence NAME`: the tiny tokenizers trained as `tests/stages/train_tokenizer` trains
  them (200 steps on DIR/NAME/windows): held-out loss over the mean frame, codebook perplexity, and the mean
  training loss of the last 20 steps over the first 20, per training seed;
- `mae --data DIR --sequence A B ... --held-out C D --variants late early --steps N`: the tiny MAE of each variant
  trained by `octo train-mae` on the windows and tokens of a training set (DIR = `sets/<name>/data`, after `dvc
  repro tokens` there) and scored on its held-out sequences: masked L1 over the median code per modality, and the
  cross-modal ratio (masked RGB with events/LiDAR partly visible over fully masked), per training seed.

    python bench/learning_spread.py overfit --seeds 0 1 2 3 4 --threads 1 2
    python bench/learning_spread.py tokenizers --data /tmp/data --sequence seed11 --seeds 0 1 2 --threads 1 2
    python bench/learning_spread.py mae --data sets/sim60/data --sequence sim60_s101 sim60_s102 sim60_s103 \
        sim60_s104 --held-out sim60_s105 sim60_s106 --modalities late early --steps 600 --seeds 0 1 --threads 2

Prints one row per (part, modality, seed, threads) and a min/max summary per (part, modality, column).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import torch

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))  # the test helpers (tests/models/synthetic.py) are imported as `tests.*`

from models.presets import build_tokenizer, preset  # noqa: E402
from tests.models.synthetic import overfit, structured_batch  # noqa: E402

# modality: (frame size or IMU shape, steps, metric) as in tests/models/test_frame_tokenizer.py / test_imu_tokenizer.py
OVERFIT = {
    "rgb": ((32, 32), 80, "l1"),
    "events": ((48, 48), 80, "active_l1"),
    "lidar": ((16, 64), 120, "l1"),
    "imu": (None, 120, "l1"),
}


def overfit_row(modality: str, seed: int) -> dict[str, float]:
    """One overfit-one-batch run: last/first of the metric and last over the best constant's L1."""
    from tests.models.test_frame_tokenizer import _best_constant_l1

    hw, steps, metric = OVERFIT[modality]
    torch.manual_seed(seed)
    cfg = preset(modality, "tiny")  # type: ignore[arg-type]
    model = build_tokenizer(dataclasses.replace(cfg, input_hw=hw) if hw else cfg)
    shape = (4, 6, 640) if modality == "imu" else (4, cfg.in_channels, *hw)  # type: ignore[misc]
    x = structured_batch(modality, shape, torch.Generator().manual_seed(seed))  # type: ignore[arg-type]
    weight = "chunk_encoder.0.weight" if modality == "imu" else "patch_embed.weight"
    history = overfit(model, modality, x, steps, input_weight=weight)  # type: ignore[arg-type]
    first, last = history[0][metric], history[-1][metric]
    constant = float((x - x.median()).abs().mean()) if modality == "imu" else _best_constant_l1(modality, x)
    return {"last/first": last / first, "last/constant": last / constant}


def tokenizer_row(modality: str, seed: int, threads: int, data: Path, sequence: str) -> dict[str, float]:
    """One tiny tokenizer training as the stage test runs it (200 steps), with training seed `seed`."""
    from stages.train_tokenizer.params import TrainTokenizerParams
    from stages.train_tokenizer.stage import run

    params = replace(TrainTokenizerParams(), modality=modality,  # type: ignore[arg-type]
                     sequences=(sequence,), steps=200, num_workers=0, threads=threads, seed=seed, figure=False)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "tokenizers" / modality
        assert run(params, {"data": data}, out) == 0
        m = torch.load(out / "model" / "tokenizer.pt", weights_only=False)["metrics"]
    return {"loss/mean_frame": m["loss_over_mean_frame"], "perplexity": m["codebook"]["perplexity"],
            "last20/first20": m["train_loss_last"] / m["train_loss_first"]}


def mae_row(variant: str, seed: int, threads: int, data: Path, sequences: list[str], held_out: list[str],
            steps: int) -> dict[str, float]:
    """One tiny MAE pretraining run (`octo train-mae` on DIR's windows and tokens) with training seed `seed`."""
    from stages.train_mae.params import TrainMaeParams
    from stages.train_mae.stage import run

    params = replace(TrainMaeParams(), variant=variant,  # type: ignore[arg-type]
                     sequences=tuple(sequences), held_out_sequences=tuple(held_out), steps=steps, threads=threads,
                     seed=seed, checkpoint_every=max(steps, 1))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "mae" / variant
        assert run(params, {"data": data, "tokens": data}, out) == 0
        m = torch.load(out / "model" / "mae.pt", weights_only=False)["metrics"]
    row = {f"{k}/median": v["over_median"] for k, v in m.items() if isinstance(v, dict) and "over_median" in v}
    if "cross_modal" in m:
        row["cross_modal"] = m["cross_modal"]["ratio"]
    row["steps/s"] = m["steps_per_s"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("part", choices=["overfit", "tokenizers", "mae"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--modalities", nargs="+", default=list(OVERFIT), help="mae: the variants")
    ap.add_argument("--data", type=Path, help="tokenizers, mae: the folder holding <sequence>/windows (and tokens)")
    ap.add_argument("--sequence", nargs="+", default=["seed11"], help="the training sequence(s)")
    ap.add_argument("--held-out", nargs="*", default=[], help="mae: the held-out sequences")
    ap.add_argument("--steps", type=int, default=600, help="mae: training steps")
    args = ap.parse_args()
    if args.part in ("tokenizers", "mae") and args.data is None:
        ap.error(f"{args.part} needs --data DIR (holding <sequence>/windows)")
    columns: dict[tuple[str, str], list[float]] = defaultdict(list)
    print("| part | modality | seed | threads | values |\n|---|---|---|---|---|")
    for modality in args.modalities:
        for threads in args.threads:
            for seed in args.seeds:
                torch.set_num_threads(threads)
                if args.part == "overfit":
                    row = overfit_row(modality, seed)
                elif args.part == "tokenizers":
                    row = tokenizer_row(modality, seed, threads, args.data, args.sequence[0])
                else:
                    row = mae_row(modality, seed, threads, args.data, args.sequence, args.held_out, args.steps)
                for k, v in row.items():
                    columns[(modality, k)].append(v)
                values = ", ".join(f"{k} {v:.3f}" for k, v in row.items())
                print(f"| {args.part} | {modality} | {seed} | {threads} | {values} |", flush=True)
    print("\n| part | modality | value | min | max | runs |\n|---|---|---|---|---|---|")
    for (modality, k), vs in columns.items():
        print(f"| {args.part} | {modality} | {k} | {min(vs):.3f} | {max(vs):.3f} | {len(vs)} |")


if __name__ == "__main__":
    main()
