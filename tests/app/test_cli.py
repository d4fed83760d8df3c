"""The stage commands derived from the registry: sequence layout, params precedence, clear errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from click.testing import CliRunner

from app.cli import octo
from pipeline.shards import open_shards


def _octo(*args: str) -> subprocess.CompletedProcess:
    """`octo ARGS` in a child process, as a user runs it (exit status and stderr as the shell sees them)."""
    code = "from app.cli import main; main()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)


def test_missing_upstream_output_is_one_clear_line(tmp_path: Path) -> None:
    (tmp_path / "seq" / "raw" / "rig").mkdir(parents=True)
    result = _octo("clock-sync", str(tmp_path / "seq"))
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert f"--decoded {tmp_path / 'seq' / 'decoded'}: no such file or directory" in result.stderr
    assert "run the stage that writes 'decoded' first" in result.stderr


def test_unknown_params_key_names_key_section_and_file(tmp_path: Path) -> None:
    params = tmp_path / "params.yaml"
    params.write_text("decode:\n  reorder_windw_ns: 5\n")
    result = _octo("decode", "--bag", str(tmp_path), "--params", str(params), "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "reorder_windw_ns" in result.stderr and "section 'decode'" in result.stderr and str(params) in result.stderr


def test_required_simulate_params_are_named(tmp_path: Path) -> None:
    result = _octo("simulate", "--seed", "1", "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and "preset" in result.stderr and "Traceback" not in result.stderr


def test_sequence_dir_fills_inputs_and_output(tmp_path: Path) -> None:
    seq = tmp_path / "drive_01"
    seq.mkdir()
    result = CliRunner().invoke(octo, ["report", str(seq), "--title", "Drive 1"])
    assert result.exit_code == 0, result.output
    assert f"wrote {seq / 'report'}" in result.output
    shards = open_shards(seq / "report", stage="report")
    assert shards.manifest["params"]["title"] == "Drive 1"
    assert "Drive 1" in (seq / "report" / "report.html").read_text()
