"""The stage contract: inputs from the sequence layout, params from defaults < params.yaml < overrides."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from pipeline.errors import ConfigError
from pipeline.stage_contract import Stage, StageInput, StageInputs, cli_option, lazy_run


@dataclass(frozen=True)
class ToyParams:
    """Parameters of the toy stage."""

    gain: float = 1.0
    mode: str = "fast"
    duration_s: float | None = field(default=None, metadata={"cli": "--duration"})


def _run(params: Any, inputs: StageInputs, out: Path) -> int:
    return 0


TOY = Stage("toy_stage", "A toy.", ToyParams,
            (StageInput("decoded", "decoded output", "decoded"),
             StageInput("truth", "truth", "raw", "truth", required=False),
             StageInput("extra", "an option only", required=False)),
            "toyed", _run)


def test_names_and_layout(tmp_path: Path) -> None:
    assert TOY.command == "toy-stage" and TOY.sources == ("decoded", "raw")
    (tmp_path / "decoded").mkdir()
    inputs = TOY.sequence_inputs(tmp_path)
    assert inputs == {"decoded": tmp_path / "decoded", "truth": None, "extra": None}
    (tmp_path / "raw" / "truth").mkdir(parents=True)
    assert TOY.sequence_inputs(tmp_path)["truth"] == tmp_path / "raw" / "truth"


def test_missing_inputs_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--decoded is required"):
        TOY.check_inputs({"decoded": None})
    with pytest.raises(ConfigError, match="no such file or directory; run the stage that writes 'decoded'"):
        TOY.check_inputs({"decoded": tmp_path / "nope"})


def test_params_precedence_and_strictness(tmp_path: Path) -> None:
    params_yaml = tmp_path / "params.yaml"
    params_yaml.write_text("toy_stage: {gain: 2, mode: slow}\nsim: {a: {gain: 3}}\n")
    assert TOY.load_params(None) == ToyParams()
    assert TOY.load_params(params_yaml) == ToyParams(gain=2.0, mode="slow")
    assert TOY.load_params(params_yaml, {"mode": "odd", "gain": None}) == ToyParams(gain=2.0, mode="odd")
    assert TOY.load_params(params_yaml, section="sim.a") == ToyParams(gain=3.0)
    params_yaml.write_text("toy_stage: {gian: 2}\n")
    with pytest.raises(ConfigError, match=r"unknown key 'gian'.*section 'toy_stage'|section 'toy_stage'.*'gian'"):
        TOY.load_params(params_yaml)


def test_cli_option_names() -> None:
    names = [cli_option(f) for f in TOY.cli_fields()]
    assert names == ["--gain", "--mode", "--duration"]


def test_lazy_run_imports_on_call(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "toy_stage_module.py").write_text("def run(params, inputs, out):\n    return params + len(inputs)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    run = lazy_run("toy_stage_module")
    assert run.__name__ == "toy_stage_module.run"
    assert run(40, {"a": None, "b": None}, tmp_path) == 42
