"""Each tiny tokenizer trained on the seed-11 mini windows beats the trivial baselines on the held-out windows and
uses its codebook; the checkpoint reloads to the same reconstructions; a killed run resumes exactly.

Bounds are set from the spread over training seeds 0-2 and 1 and 2 threads (`bench/learning_spread.py
tokenizers`, 200 steps, seed-11 windows; 2026-12-25, 2-core AMD EPYC host), to catch a model that learned nothing
while holding on any CPU:

| modality | held-out loss / mean frame | perplexity | train loss last 20 / first 20 steps |
|---|---|---|---|
| RGB | 0.479-0.487 | 14.4-24.9 | 0.147-0.162 |
| events | 0.669-0.670 (/ zero frame 1.01) | 4.3-8.2 | 0.721-0.787 |
| LiDAR | 0.534-0.631 | 37.8-53.0 | 0.158-0.175 |
| IMU | 0.572-0.626, and 0.896-0.901 (seed 2) | 1.7-11.2 | 0.718-0.901 |

- `MAX_LOSS_OVER_MEAN_FRAME` 0.8: a model that learned nothing (a detached STE, the random initial weights, an EMA
  that still holds them) scores at or above about 1, since the best input-independent output is no better than
  the mean frame.
- Events: the tiny tokenizer learns little beyond "no activity" in 200 steps (its reconstructions are ~0.1x the
  inputs' magnitude), which under the balanced loss already beats the mean frame, so the events check is against
  the zero frame: not worse than predicting nothing (`MAX_EVENTS_LOSS_OVER_ZERO`, measured 1.01 in every run).
- IMU: one seed in three or five collapses its codebook (perplexity 1.7-4.6, 0.89-0.90 of the mean window, at
  200 and 400 steps and both thread counts; at 400 steps seeds 0-4 give 0.563-0.573 but seed 2), so a single seed
  cannot carry a bound on any CPU; the test trains `IMU_SEEDS` and requires the best of them to meet the bounds
  (all five collapse with a chance of about (1/3)^5 = 0.4 % at the measured rate; a broken model always fails).
- `MIN_PERPLEXITY`: a collapsed codebook (one code for everything) scores 1; the IMU floor is lower because the
  mini drive's 16 chunks of a window are nearly alike.
- `MAX_TRAIN_LOSS_FALL`: the mean training loss of the last 20 steps over the first 20 (a single step's loss is one
  noisy, augmented batch); RGB and LiDAR fall to under 0.2, events and IMU (balanced, augmented) to 0.72-0.88.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from models.presets import build_tokenizer, preset
from stages.train_tokenizer.params import TrainTokenizerParams
from stages.train_tokenizer.trainer import Run, fit_input, train
from stages.windows.api import FrameDataset, input_statistics

MAX_LOSS_OVER_MEAN_FRAME = 0.8
MAX_EVENTS_LOSS_OVER_ZERO = 1.05
MIN_PERPLEXITY = {"rgb": 4.0, "events": 3.0, "lidar": 4.0, "imu": 2.0}
MAX_TRAIN_LOSS_FALL = {"rgb": 0.4, "events": 0.95, "lidar": 0.4, "imu": 0.95}
IMU_SEEDS = (0, 1, 2, 3, 4)
STEPS = 200


@pytest.fixture(scope="module")
def data_dir(windows_seed11_run: Path) -> Path:
    return windows_seed11_run.parent.parent  # <data>/seed11/windows


@pytest.mark.parametrize("modality", ["rgb", "events", "lidar", "imu"])
def test_tiny_tokenizer_beats_the_mean_frame_on_held_out_windows(data_dir: Path, modality: str,
                                                                 tmp_path: Path) -> None:
    from stages.train_tokenizer.stage import run

    runs = {}
    for seed in IMU_SEEDS if modality == "imu" else (0,):
        params = replace(TrainTokenizerParams(), modality=modality, sequences=("seed11",), steps=STEPS, seed=seed,
                         num_workers=0, threads=2, figure=False)  # type: ignore[arg-type]
        out = tmp_path / f"seed{seed}" / "tokenizers" / modality
        assert run(params, {"data": data_dir}, out) == 0
        assert not out.with_name(f".{modality}.resume").exists()
        runs[seed] = (out, torch.load(out / "model" / "tokenizer.pt", weights_only=False))
    out, checkpoint = min(runs.values(), key=lambda r: r[1]["metrics"]["loss_over_mean_frame"])
    m = checkpoint["metrics"]
    assert m["frames"] > 0 and m["steps"] == STEPS
    assert m["loss_over_mean_frame"] <= MAX_LOSS_OVER_MEAN_FRAME, m
    if modality == "events":
        assert m["loss_over_zero_frame"] <= MAX_EVENTS_LOSS_OVER_ZERO, m
    assert m["codebook"]["perplexity"] >= MIN_PERPLEXITY[modality], m["codebook"]
    assert m["train_loss_last"] <= MAX_TRAIN_LOSS_FALL[modality] * m["train_loss_first"], m

    # the stored weights give the stored held-out score back
    model = build_tokenizer(preset(modality, "tiny"))  # type: ignore[arg-type]
    model.load_state_dict(checkpoint["state_dict"])
    model.eval()
    stats = None if checkpoint["input_mean"] is None else (np.asarray(checkpoint["input_mean"]),
                                                            np.asarray(checkpoint["input_std"]))
    held = FrameDataset([data_dir / "seed11" / "windows"], ["val", "test"], modality, stats)  # type: ignore[arg-type]
    config = preset(modality, "tiny")  # type: ignore[arg-type]
    from models.losses import reconstruction_loss

    batch, total, n = config.batch_size, 0.0, 0
    with torch.no_grad():  # batched as the stage scores (the events loss balances within a batch)
        for start in range(0, len(held), batch):
            x = fit_input(torch.stack([held[i][0] for i in range(start, min(start + batch, len(held)))]), config)
            loss, _ = reconstruction_loss(modality, model(x)[0], x)  # type: ignore[arg-type]
            total, n = total + float(loss) * x.shape[0], n + x.shape[0]
    assert total / n == pytest.approx(m["model"]["loss"], rel=1e-4)


def test_a_killed_run_resumes_to_the_uninterrupted_weights(windows_seed11_run: Path, tmp_path: Path) -> None:
    torch.set_num_threads(2)
    dirs = [windows_seed11_run]
    stats = input_statistics(dirs, "imu")
    data = FrameDataset(dirs, "train", "imu", stats)
    config = replace(preset("imu", "tiny"), batch_size=4)
    spec = Run(config, steps=12, batch_size=4, seed=3, data_hashes={"d": "x"}, checkpoint_every=5)

    def fresh() -> torch.nn.Module:
        torch.manual_seed(0)
        return build_tokenizer(config)

    straight = train(fresh(), data, spec, torch.device("cpu"), tmp_path / "a")
    stopped = train(fresh(), data, spec, torch.device("cpu"), tmp_path / "b", until_step=7)
    assert stopped.step == 7
    resumed = train(fresh(), data, spec, torch.device("cpu"), tmp_path / "b")
    assert resumed.resumed_from == 7 and resumed.step == 12
    assert resumed.losses == pytest.approx(straight.losses, rel=1e-5)
    for (name, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=name)
    other = train(fresh(), data, replace(spec, seed=4), torch.device("cpu"), tmp_path / "b")
    assert other.resumed_from == 0  # another run's checkpoint is not resumed


def test_ddp_under_torchrun_trains_and_rank_0_writes(data_dir: Path, tmp_path: Path) -> None:
    """Two CPU processes (gloo) under torchrun, as the paper preset runs on GPUs: one output, the asked steps
    (20: OneCycle's warm-up of pct_start 0.1 needs more than 10)."""
    import subprocess
    import sys

    bin_dir = Path(sys.executable).parent
    out = tmp_path / "tokenizers" / "imu"
    cmd = [str(bin_dir / "torchrun"), "--standalone", "--nproc_per_node", "2", str(bin_dir / "octo"),
           "train-tokenizer", str(data_dir), "--modality", "imu", "--steps", "20", "--batch-size", "2",
           "--num-workers", "0", "--threads", "1", "--no-figure", "--out", str(out)]
    params = tmp_path / "params.yaml"
    params.write_text("train_tokenizer:\n  sequences: [seed11]\n")
    done = subprocess.run([*cmd, "--params", str(params)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    m = torch.load(out / "model" / "tokenizer.pt", weights_only=False)["metrics"]
    assert m["steps"] == 20
