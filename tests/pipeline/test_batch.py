"""`octo batch`: a per-sequence stage fans out over dask; a bad sequence is reported, the others complete."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from pipeline.batch import run_batch
from pipeline.cli import octo
from pipeline.shards import open_shards
from stages.simulate.presets import get_preset
from stages.simulate.run import simulate


def test_batch_decode_over_sequences(tmp_path: Path) -> None:
    data = tmp_path / "data"
    for name, seed in (("a", 1), ("b", 2)):
        simulate(get_preset("sync", 8.0), seed, (), data / name / "raw")
    params = tmp_path / "params.yaml"
    params.write_text("sequences: [a, b, missing]\n")
    results = run_batch("decode", params, data, scheduler=None)
    assert [r.item.sequence_dir.name for r in results] == ["a", "b", "missing"]
    assert [r.value for r in results[:2]] == [0, 0]
    assert results[2].error is not None and "missing" in results[2].error
    for name in "ab":
        shards = open_shards(data / name / "decoded", stage="decode")
        assert shards.streams["imu/imu"]["rows"] > 3000
    result = CliRunner().invoke(octo, ["batch", "decode", "--params", str(params), "--data", str(data)])
    assert result.exit_code == 1 and "missing: error" in result.output and "a: exit 0" in result.output
