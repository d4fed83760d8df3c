"""The MAE stage on the seed-11 windows and their token targets: a short run writes a scored checkpoint that
reloads to its own scores, a killed run resumes to the uninterrupted weights, and mismatched inputs are refused.

These check the stage's plumbing; what the model learns is checked on one batch in tests/models/test_mae.py and
on held-out sequences by `dvc repro` of a training set (the learning bounds need more data than CI can make).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from models.mae import MaskedAutoencoder
from models.training import Run, train
from pipeline.errors import OctoError
from stages.tokens.api import open_tokens, tokenizer_hashes
from stages.train_mae.data import MaeWindows
from stages.train_mae.evaluate import evaluate, median_codes
from stages.train_mae.params import TrainMaeParams
from stages.train_mae.stage import MaeRunConfig, mae_config, mae_step_loss, run
from stages.windows.api import input_statistics

SHORT = replace(TrainMaeParams(), sequences=("seed11",), steps=12, batch_size=4, threads=1, eval_masks=1,
                checkpoint_every=6)


def _inputs(tokens_seed11: Path) -> dict[str, Path]:
    data = tokens_seed11.parent.parent  # <data>/seed11/{windows,tokens}
    return {"data": data, "tokens": data}


@pytest.mark.parametrize("variant", ["late", "early", "rgb_image", "rgb_video"])
def test_a_short_run_writes_a_checkpoint_that_reloads_to_its_scores(tokens_seed11: Path, tmp_path: Path,
                                                                     variant: str) -> None:
    p = replace(SHORT, variant=variant)  # type: ignore[arg-type]
    out = tmp_path / "mae" / variant
    assert run(p, _inputs(tokens_seed11), out) == 0
    checkpoint = torch.load(out / "model" / "mae.pt", weights_only=False)
    m = checkpoint["metrics"]
    assert m["steps"] == 12 and m["held_out_split"] == "by time" and m["held_out_items"] > 0
    assert checkpoint["tokenizers"] == tokenizer_hashes(open_tokens(tokens_seed11))
    config = mae_config(p)
    for spec in config.modalities:
        scores = m[spec.name]
        assert scores["masked_tokens"] > 0 and 0 < scores["median_code_l1"] < 2, (spec.name, scores)
        assert all(v == v for v in scores.values()), scores  # no NaN
        assert (scores["previous_l1"] is None) == (spec.frames == 1), scores  # one frame: no previous step
    assert ("cross_modal" in m) == (variant in ("late", "early"))
    assert json.loads((out / "metrics" / "metrics.json").read_text())["steps"] == 12
    assert not (tmp_path / "mae" / f".{variant}.resume").exists()

    # the stored weights give the stored held-out scores back
    model = MaskedAutoencoder(config)
    model.load_state_dict(checkpoint["state_dict"])
    windows = [tokens_seed11.parent / "windows"]
    stats = {s.name: input_statistics(windows, s.name) for s in config.modalities}
    train_data = MaeWindows(windows, [tokens_seed11], ["train"], config.modalities, stats, "tiny")  # type: ignore[arg-type]
    held = MaeWindows(windows, [tokens_seed11], ["val", "test"], config.modalities, stats, "tiny")  # type: ignore[arg-type]
    again = evaluate(model, held, median_codes(train_data), torch.device("cpu"), 4, 1)
    for spec in config.modalities:
        assert again[spec.name]["masked_l1"] == pytest.approx(m[spec.name]["masked_l1"], rel=1e-5)


def test_a_killed_run_resumes_to_the_uninterrupted_weights(tokens_seed11: Path, tmp_path: Path) -> None:
    torch.set_num_threads(1)
    p = replace(SHORT, variant="late")
    config = mae_config(p)
    windows = [tokens_seed11.parent / "windows"]
    stats = {s.name: input_statistics(windows, s.name) for s in config.modalities}
    data = MaeWindows(windows, [tokens_seed11], ["train"], config.modalities, stats, "tiny")  # type: ignore[arg-type]
    spec = Run(MaeRunConfig(config, p.lr, p.weight_decay, p.grad_clip), steps=12, batch_size=2, seed=3,
               data_hashes={"d": "x"}, checkpoint_every=4)
    cpu = torch.device("cpu")

    def fresh() -> MaskedAutoencoder:
        torch.manual_seed(0)
        return MaskedAutoencoder(config)

    def go(model: MaskedAutoencoder, where: str, until: int | None = None):  # type: ignore[no-untyped-def]
        return train(model, data, spec, cpu, tmp_path / where, mae_step_loss(model, 3, cpu), until, "train_mae")

    straight = go(fresh(), "a")
    stopped = go(fresh(), "b", until=7)
    assert stopped.step == 7
    m = fresh()
    resumed = go(m, "b")
    assert resumed.resumed_from == 7 and resumed.step == 12
    assert resumed.losses == pytest.approx(straight.losses, rel=1e-5)
    for (name, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=name)


def test_tokens_made_from_other_windows_are_refused(tokens_seed11: Path, tmp_path: Path) -> None:
    data = tmp_path / "data"
    (data / "seed11").mkdir(parents=True)
    (data / "seed11" / "windows").symlink_to(tokens_seed11.parent / "windows")
    stale = data / "seed11" / "tokens"
    shutil.copytree(tokens_seed11, stale)
    manifest = json.loads((stale / "_manifest.json").read_text())
    manifest["inputs"]["windows"] = "0" * 64  # as if the windows were rebuilt after the tokens
    (stale / "_manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(OctoError, match=r"another windows output.*rerun `octo tokens`"):
        run(replace(SHORT, variant="late"), {"data": data, "tokens": data}, tmp_path / "mae" / "late")
    assert not (tmp_path / "mae" / "late").exists()


def test_params_that_cannot_split_by_sequence_are_refused(tokens_seed11: Path, tmp_path: Path) -> None:
    bad = replace(SHORT, variant="late", held_out_sequences=("seed11",))
    with pytest.raises(OctoError, match="both training and held-out"):
        run(bad, _inputs(tokens_seed11), tmp_path / "mae")
