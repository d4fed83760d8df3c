"""Config: YAML sections load into frozen dataclasses; bad keys and types are named errors."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from pipeline.config import load_section, to_jsonable
from pipeline.errors import ConfigError


@dataclass(frozen=True)
class Inner:
    r_var_s2: float
    q_diag: tuple[float, float] = (1e-10, 1e-13)


@dataclass(frozen=True)
class Section:
    seed: int
    preset: Literal["sync", "mini", "full"]
    topics: tuple[str, ...] = ()
    faults: list[str] = field(default_factory=list)
    out: Path | None = None
    clocks: dict[str, Inner] = field(default_factory=dict)


def _file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(text)
    return path


def test_valid_section_loads_into_frozen_dataclass(tmp_path: Path) -> None:
    path = _file(
        tmp_path,
        "sim:\n  seed: 3\n  preset: mini\n  topics: [a, b]\n  out: data/x\n"
        "  clocks:\n    imu: {r_var_s2: 1, q_diag: [1.0e-8, 1.0e-10]}\n",
    )
    cfg = load_section(path, "sim", Section)
    assert cfg == Section(3, "mini", ("a", "b"), [], Path("data/x"), {"imu": Inner(1.0, (1e-8, 1e-10))})
    with pytest.raises(AttributeError):
        cfg.seed = 4  # type: ignore[misc]
    assert to_jsonable(cfg)["clocks"]["imu"]["q_diag"] == [1e-8, 1e-10]


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("sim:\n  seed: 1\n  preset: mini\n  sead: 2\n", r"section 'sim': unknown key 'sead'"),
        ("sim:\n  seed: one\n  preset: mini\n", r"section 'sim'\.seed: expected an integer, got str 'one'"),
        ("sim:\n  seed: true\n  preset: mini\n", r"sim'\.seed: expected an integer, got bool"),
        ("sim:\n  seed: 1\n  preset: huge\n", r"sim'\.preset: 'huge' is not one of"),
        ("sim:\n  preset: mini\n", r"section 'sim': missing required key 'seed'"),
        ("other: {}\n", r"missing section 'sim'"),
        (
            "sim:\n  seed: 1\n  preset: mini\n  clocks: {imu: {r_var_s2: x}}\n",
            r"clocks\.imu\.r_var_s2: expected a number",
        ),
        ("sim:\n  seed: 1\n  preset: mini\n  clocks: {imu: {r: 1}}\n", r"clocks\.imu: unknown key 'r'"),
        ("sim:\n  seed: 1\n  preset: mini\n  topics: a\n", r"sim'\.topics: expected a list"),
    ],
)
def test_bad_sections_name_key_section_and_file(tmp_path: Path, text: str, pattern: str) -> None:
    path = _file(tmp_path, text)
    with pytest.raises(ConfigError, match=pattern) as info:
        load_section(path, "sim", Section)
    assert str(path) in str(info.value)


def test_missing_or_invalid_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        load_section(tmp_path / "nope.yaml", "sim", Section)
    path = _file(tmp_path, "sim: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_section(path, "sim", Section)
