"""`octo batch`: a per-sequence stage fans out over dask; a bad sequence is reported, the others complete."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from app.batch import run_batch
from app.cli import octo
from app.registry import STAGES
from pipeline.shards import open_shards


def test_batch_decode_over_sequences(tmp_path: Path, mini_faults_run: Path, sync_faults_run: Path) -> None:
    data = tmp_path / "data"
    for name, run in (("a", mini_faults_run), ("b", sync_faults_run)):
        (data / name).mkdir(parents=True)
        (data / name / "raw").symlink_to(run)
    params = tmp_path / "params.yaml"
    params.write_text("sequences: [a, b, missing]\ndecode: {}\n")
    results = run_batch(STAGES["decode"], params, data, scheduler=None)
    assert [r.item.sequence_dir.name for r in results] == ["a", "b", "missing"]
    assert [r.value for r in results[:2]] == [0, 0]
    assert results[2].error is not None and "missing" in results[2].error
    for name in "ab":
        shards = open_shards(data / name / "decoded", stage="decode")
        assert shards.streams["imu/imu"]["rows"] > 3000
    result = CliRunner().invoke(octo, ["batch", "decode", "--params", str(params), "--data", str(data)])
    assert result.exit_code == 1 and "missing: error" in result.output and "a: exit 0" in result.output


def test_batch_refuses_unknown_params_key(tmp_path: Path) -> None:
    params = tmp_path / "params.yaml"
    params.write_text("sequences: [a]\ndecode: {no_such_key: 1}\n")
    result = CliRunner().invoke(octo, ["batch", "decode", "--params", str(params), "--data", str(tmp_path)],
                                standalone_mode=False)
    assert "no_such_key" in str(result.exception)
