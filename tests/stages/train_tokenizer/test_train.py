"""Each tiny tokenizer trained on the seed-11 mini windows beats the mean-frame baseline on the held-out windows
and uses its codebook; the checkpoint reloads to the same reconstructions; a killed run resumes exactly.

Margins (chosen to catch a broken model, not tuned to pass): the held-out reconstruction loss is at most
`MAX_LOSS_OVER_MEAN_FRAME` of the mean frame's (a model that learned nothing, a detached STE, the random initial
weights or an EMA that still holds them score at or above 1: the best input-independent output is no better than
the mean frame); the held-out tokens' codebook perplexity is at least `MIN_PERPLEXITY` (a collapsed codebook,
one code for everything, scores 1; the IMU floor is lower because the mini drive's 16 chunks of a window are
nearly alike, so few distinct codes are right there). Measured on this sequence at 200 steps: loss over the mean
frame RGB 0.48, events 0.67, LiDAR 0.63, IMU 0.62; perplexity 21, 9.1, 39, 7.4.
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
MIN_PERPLEXITY = {"rgb": 4.0, "events": 4.0, "lidar": 4.0, "imu": 2.0}
STEPS = 200


@pytest.fixture(scope="module")
def data_dir(windows_seed11_run: Path) -> Path:
    return windows_seed11_run.parent.parent  # <data>/seed11/windows


@pytest.mark.parametrize("modality", ["rgb", "events", "lidar", "imu"])
def test_tiny_tokenizer_beats_the_mean_frame_on_held_out_windows(data_dir: Path, modality: str,
                                                                 tmp_path: Path) -> None:
    from stages.train_tokenizer.stage import run

    params = replace(TrainTokenizerParams(), modality=modality, sequences=("seed11",), steps=STEPS,
                     num_workers=0, threads=2)  # type: ignore[arg-type]
    out = tmp_path / "tokenizers" / modality
    assert run(params, {"data": data_dir}, out) == 0
    checkpoint = torch.load(out / "model" / "tokenizer.pt", weights_only=False)
    m = checkpoint["metrics"]
    assert m["frames"] > 0 and m["steps"] == STEPS
    assert m["loss_over_mean_frame"] <= MAX_LOSS_OVER_MEAN_FRAME, m
    assert m["codebook"]["perplexity"] >= MIN_PERPLEXITY[modality], m["codebook"]
    assert m["train_loss_last"] < 0.8 * m["train_loss_first"], m
    assert not (tmp_path / "tokenizers" / f".{modality}.resume").exists()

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
