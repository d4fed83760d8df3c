"""The registry is the one description of the stages: dvc.yaml, params.yaml and the CLI follow it."""

from __future__ import annotations

from pathlib import Path

import yaml
from click.testing import CliRunner

from app.cli import octo
from app.registry import STAGES, per_sequence_stages
from pipeline.dvc_check import drift, expected_dvc_stage

REPO_ROOT = Path(__file__).resolve().parents[2]


def test_dvc_yaml_and_params_follow_the_registry() -> None:
    assert drift(STAGES.values(), REPO_ROOT / "dvc.yaml", REPO_ROOT / "params.yaml") == []


def _write(tmp_path: Path, dvc: dict, params_text: str | None = None) -> tuple[Path, Path]:
    dvc_path, params_path = tmp_path / "dvc.yaml", tmp_path / "params.yaml"
    dvc_path.write_text(yaml.safe_dump(dvc))
    params_path.write_text(params_text if params_text is not None else (REPO_ROOT / "params.yaml").read_text())
    return dvc_path, params_path


def test_drift_is_caught(tmp_path: Path) -> None:
    doc = yaml.safe_load((REPO_ROOT / "dvc.yaml").read_text())
    doc["stages"]["clock_sync"]["do"]["deps"].remove("data/${item}/decoded")  # an input DVC would not track
    doc["stages"]["decode"]["do"]["params"] = []  # params DVC would not track
    doc["stages"]["orphan"] = {"cmd": "true"}  # a stage nobody declared
    del doc["stages"]["report"]  # a declared stage DVC would never run
    problems = drift(STAGES.values(), *_write(tmp_path, doc))
    assert any("clock_sync.do.deps" in p for p in problems)
    assert any("decode.do.params" in p for p in problems)
    assert any("'orphan' is not in the registry" in p for p in problems)
    assert any("no stage 'report'" in p for p in problems)


def test_params_drift_is_caught(tmp_path: Path) -> None:
    doc = yaml.safe_load((REPO_ROOT / "dvc.yaml").read_text())
    params = yaml.safe_load((REPO_ROOT / "params.yaml").read_text())
    params["clock_sync"]["renamed_key"] = 1
    del params["decode"]
    problems = drift(STAGES.values(), *_write(tmp_path, doc, yaml.safe_dump(params)))
    assert any("renamed_key" in p for p in problems)
    assert any("no `decode` section" in p for p in problems)


def test_every_stage_has_a_command_and_batch_offers_the_per_sequence_ones() -> None:
    runner = CliRunner()
    for stage in STAGES.values():
        result = runner.invoke(octo, [stage.command, "--help"])
        assert result.exit_code == 0, result.output
        for spec in stage.inputs:
            assert spec.option in result.output
        assert "--params" in result.output and "--out" in result.output
    stage_param = next(p for p in octo.commands["batch"].params if p.name == "stage")
    assert list(stage_param.type.choices) == [s.command for s in per_sequence_stages()]  # type: ignore[attr-defined]
    assert "simulate" not in stage_param.type.choices  # type: ignore[attr-defined]


def test_expected_entries_name_the_stage_package() -> None:
    params_doc = yaml.safe_load((REPO_ROOT / "params.yaml").read_text())
    for stage in STAGES.values():
        want = expected_dvc_stage(stage, params_doc)
        assert f"stages/{stage.name}" in want["do"]["deps"]
        per_item = "/${item}" if stage.foreach == "modalities" else ""
        assert want["do"]["outs"][0].endswith(f"/{stage.output}{per_item}")


def test_a_per_modality_stage_depends_on_every_listed_sequence() -> None:
    stage = STAGES["train_tokenizer"]
    want = expected_dvc_stage(stage, {"train_tokenizer": {"sequences": ["a", "b"]}})
    assert want["foreach"] == "${train_tokenizer.modalities}"
    assert want["do"]["deps"][:2] == ["data/a/windows", "data/b/windows"]
    assert want["do"]["cmd"] == "octo train-tokenizer data --modality ${item} --params params.yaml"
