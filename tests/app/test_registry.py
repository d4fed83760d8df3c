"""The registry is the one description of the stages: dvc.yaml, params.yaml and the CLI follow it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from app.cli import octo
from app.registry import STAGES, per_sequence_stages
from pipeline.config import read_yaml
from pipeline.dvc_check import drift, expected_dvc_stage, render_dvc_yaml

REPO_ROOT = Path(__file__).resolve().parents[2]


def test_dvc_yaml_and_params_follow_the_registry() -> None:
    assert drift(STAGES.values(), REPO_ROOT / "dvc.yaml", REPO_ROOT / "params.yaml") == []
    rendered = render_dvc_yaml(STAGES.values(), read_yaml(REPO_ROOT / "params.yaml"))
    assert (REPO_ROOT / "dvc.yaml").read_text() == rendered, "dvc.yaml is generated: run `octo dvc-yaml`"


def _dvc_project(tmp_path: Path, params_text: str) -> Path:
    """A DVC project (no git) holding this repo's dvc.yaml and the given params.yaml."""
    (tmp_path / "dvc.yaml").write_text((REPO_ROOT / "dvc.yaml").read_text())
    (tmp_path / "params.yaml").write_text(params_text)
    dvc = Path(sys.executable).parent / "dvc"
    subprocess.run([str(dvc), "init", "--no-scm", "-q"], cwd=tmp_path, check=True, capture_output=True)
    return tmp_path


def _dag_edges(project: Path) -> set[tuple[str, str]]:
    """The (from, to) edges of the DAG `dvc dag` builds from the project's dvc.yaml and params.yaml."""
    dvc = Path(sys.executable).parent / "dvc"
    done = subprocess.run([str(dvc), "dag", "--dot"], cwd=project, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    edges = set()
    for line in done.stdout.splitlines():
        if "->" in line:
            a, b = (part.strip().strip(";").strip('"') for part in line.split("->"))
            edges.add((a, b))
    return edges


def _added_sequence(params_text: str, name: str, replace_mini: bool) -> str:
    """params.yaml with simulated sequence `name` added the README's way: under `sequences` and `simulate`."""
    listed = f"  - {name}\n" if replace_mini else f"  - mini\n  - {name}\n"
    text = params_text.replace("sequences: &sequences\n  - mini\n", "sequences: &sequences\n" + listed)
    entry = f"  {name}:\n    preset: mini\n    seed: 3\n    duration_s: 15.0\n"
    text = text.replace("simulate:\n  mini:\n", "simulate:\n" + entry + "  mini:\n")
    if replace_mini:
        text = text.replace("  mini:\n    preset: mini\n    seed: 0\n    duration_s: 15.0\n    faults: \"\"\n", "")
    assert text != params_text and (f"- {name}" in text)
    return text


@pytest.mark.parametrize("replace_mini", [False, True], ids=["added", "mini-replaced"])
def test_a_sequence_added_through_params_yaml_is_in_the_dag_dvc_builds(tmp_path: Path, replace_mini: bool) -> None:
    params_text = _added_sequence((REPO_ROOT / "params.yaml").read_text(), "extra", replace_mini)
    project = _dvc_project(tmp_path, params_text)
    runner = CliRunner()

    # before `octo dvc-yaml`, a stage run by DVC refuses to start, naming the fix
    env = {**os.environ, "DVC_ROOT": str(project)}
    stale = runner.invoke(octo, ["decode", str(project / "data" / "extra")], env=env)
    assert stale.exit_code != 0 and "octo dvc-yaml" in str(stale.exception)

    result = runner.invoke(octo, ["dvc-yaml", "--params", str(project / "params.yaml"),
                                  "--out", str(project / "dvc.yaml")])
    assert result.exit_code == 0, result.output
    assert runner.invoke(octo, ["dvc-yaml", "--check", "--params", str(project / "params.yaml"),
                                "--out", str(project / "dvc.yaml")]).exit_code == 0
    edges = _dag_edges(project)
    nodes = {n for e in edges for n in e}
    per_sequence = ["simulate", *[s.name for s in per_sequence_stages()]]
    for name in per_sequence:
        assert f"{name}@extra" in nodes, name
        assert (f"{name}@mini" in nodes) != replace_mini, name
    doc = yaml.safe_load(params_text)
    across = [s for s in STAGES.values() if s.across_field is not None]
    assert {s.name for s in across} >= {"train_tokenizer", "train_mae"}
    for stage in across:  # every stage over all sequences depends on each listed sequence's outputs it reads
        for entry in doc[stage.name][stage.foreach]:
            for source in stage.sources:
                assert (f"{source}@extra", f"{stage.name}@{entry}") in edges, (stage.name, entry, source)
                assert ((f"{source}@mini", f"{stage.name}@{entry}") in edges) != replace_mini
    for modality in doc["train_tokenizer"]["modalities"]:  # and a shared input links the sequence to them all
        assert (f"train_tokenizer@{modality}", "tokens@extra") in edges
    assert ("simulate@extra", "decode@extra") in edges and ("windows@extra", "report@extra") in edges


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
        per_item = "/${item}" if stage.across_field is not None else ""
        assert want["do"]["outs"][0].endswith(f"/{stage.output}{per_item}")


def test_a_per_modality_stage_depends_on_every_listed_sequence() -> None:
    stage = STAGES["train_tokenizer"]
    want = expected_dvc_stage(stage, {"train_tokenizer": {"sequences": ["a", "b"]}})
    assert want["foreach"] == "${train_tokenizer.modalities}"
    assert want["do"]["deps"][:2] == ["data/a/windows", "data/b/windows"]
    assert want["do"]["cmd"] == "octo train-tokenizer data --modality ${item} --params params.yaml"
