"""Shard store: bounded parts, atomic completion, refusal of incomplete or unknown outputs, input hashes."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from pipeline.errors import ShardError
from pipeline.shards import MANIFEST_NAME, ShardWriter, open_shards
from schemas.shards import EVENTS_CD

REPO_ROOT = Path(__file__).resolve().parents[2]


def _events(n: int, start: int = 0) -> dict[str, np.ndarray]:
    t = np.arange(start, start + n, dtype=np.int64)
    return {
        "t_us": t,
        "x": (t % 320).astype(np.uint16),
        "y": (t % 240).astype(np.uint16),
        "p": (t % 2).astype(np.uint8),
    }


def _write(out: Path, inputs: dict[str, Path] | None = None, n: int = 2_500) -> None:
    with ShardWriter(out, "test", {"a": 1}, inputs=inputs, rows_per_part=1_000) as w:
        table = w.table("cam/cd", EVENTS_CD)
        for start in range(0, n, 700):
            table.append(_events(min(700, n - start), start))
        w.write_npz("scan", "000000", range_mm=np.arange(12, dtype=np.uint32).reshape(3, 4))
        w.count("cam/cd", "malformed", 2)
        w.set_info("cam/cd", first_t_us=0)


def test_round_trip_in_bounded_parts(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _write(out)
    shards = open_shards(out, stage="test")
    rec = shards.streams["cam/cd"]
    assert rec["files"] == ["part-00000.parquet", "part-00001.parquet", "part-00002.parquet"]
    assert rec["rows"] == 2_500 and rec["counts"] == {"malformed": 2}
    table = shards.read_table("cam/cd")
    assert table.schema.equals(EVENTS_CD)
    np.testing.assert_array_equal(table["t_us"].to_numpy(), np.arange(2_500))
    batches = list(shards.iter_batches("cam/cd", batch_rows=400))
    assert max(b.num_rows for b in batches) <= 400 and sum(b.num_rows for b in batches) == 2_500
    np.testing.assert_array_equal(shards.npz("scan", "000000")["range_mm"][2], [8, 9, 10, 11])
    assert shards.manifest["params"] == {"a": 1} and len(shards.manifest["params_hash"]) == 64


def test_same_input_gives_identical_bytes(tmp_path: Path) -> None:
    _write(tmp_path / "a")
    _write(tmp_path / "b")
    for rel in ["cam/cd/part-00001.parquet", "scan/000000.npz", MANIFEST_NAME]:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_schema_mismatch_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ShardError, match="missing"), ShardWriter(tmp_path / "o", "t", {}) as w:
        w.table("s", EVENTS_CD).append({"t_us": np.zeros(3, np.int64)})
    assert not (tmp_path / "o").exists()
    with pytest.raises(pa.ArrowInvalid), ShardWriter(tmp_path / "o", "t", {}) as w:
        bad = _events(3)
        bad["x"] = np.array([-1, 2, 3])
        w.table("s", EVENTS_CD).append(bad)
    assert not (tmp_path / "o").exists()


def test_killed_writer_leaves_nothing_a_reader_accepts_and_next_run_completes(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _write(out)  # a previous complete output exists
    script = textwrap.dedent(f"""
        import os, sys
        import numpy as np
        sys.path.insert(0, {str(REPO_ROOT)!r})
        from pipeline.shards import ShardWriter
        from schemas.shards import EVENTS_CD
        w = ShardWriter({str(out)!r}, "test", {{"a": 2}}, rows_per_part=10).__enter__()
        t = np.arange(100, dtype=np.int64)
        w.table("cam/cd", EVENTS_CD).append(dict(t_us=t, x=t.astype(np.uint16), y=t.astype(np.uint16),
                                                  p=(t % 2).astype(np.uint8)))
        os._exit(9)  # dies mid-write: no manifest, no rename
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 9, proc.stderr
    partial = list(tmp_path.glob(".out.partial-*"))
    assert partial, "the dead writer's staging directory should remain"
    with pytest.raises(ShardError, match="incomplete"):
        open_shards(partial[0])
    assert open_shards(out).manifest["params"] == {"a": 1}  # the old complete output is untouched

    (out / MANIFEST_NAME).unlink()  # an output whose manifest is gone is incomplete
    with pytest.raises(ShardError, match="incomplete"):
        open_shards(out)
    _write(out)  # the next run completes and removes stale staging directories
    assert open_shards(out).streams["cam/cd"]["rows"] == 2_500
    assert not list(tmp_path.glob(".out.partial-*"))


def test_exception_inside_writer_discards_everything(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), ShardWriter(tmp_path / "o", "t", {}) as w:
        w.table("s", EVENTS_CD).append(_events(10))
        raise RuntimeError("stage failed")
    assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".o.partial-*"))


def test_bad_manifests_are_refused_with_the_reason(tmp_path: Path) -> None:
    out = tmp_path / "out"
    _write(out)
    manifest = json.loads((out / MANIFEST_NAME).read_text())
    manifest["schema_version"] = 999
    (out / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(ShardError, match="schema version 999"):
        open_shards(out)
    (out / MANIFEST_NAME).write_text("{not json")
    with pytest.raises(ShardError, match="not valid JSON"):
        open_shards(out)
    with pytest.raises(ShardError, match="no such shard directory"):
        open_shards(tmp_path / "nothing")


def test_manifest_carries_hashes_of_its_inputs(tmp_path: Path) -> None:
    up = tmp_path / "upstream"
    _write(up)
    raw = tmp_path / "raw.bin"
    raw.write_bytes(b"abc")
    down = tmp_path / "down"
    _write(down, inputs={"decoded": up, "file": raw})
    first = open_shards(down).manifest["inputs"]
    assert set(first) == {"decoded", "file"}
    _write(up, n=2_600)  # upstream changes -> its manifest hash changes
    raw.write_bytes(b"abd")
    _write(down, inputs={"decoded": up, "file": raw})
    second = open_shards(down).manifest["inputs"]
    assert first["decoded"] != second["decoded"] and first["file"] != second["file"]
    with pytest.raises(ShardError, match="does not exist"):
        _write(tmp_path / "x", inputs={"missing": tmp_path / "missing"})


def test_background_writes_raise_in_the_caller_and_stay_bounded() -> None:
    from pipeline.shards import BackgroundWrites

    writes = BackgroundWrites(max_pending=2)
    done: list[int] = []
    for i in range(5):
        writes.submit(done.append, i)
        assert len(writes._pending) <= 2
    writes.wait()
    assert done == [0, 1, 2, 3, 4]  # one thread: in submission order

    def fail() -> None:
        raise OSError("disk full")

    writes.submit(fail)
    with pytest.raises(OSError, match="disk full"):
        writes.wait()
    writes.close()


def test_a_failed_background_write_fails_the_commit(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(OSError), ShardWriter(out, "test", {}) as w:
        w.write_npz("scan", "000000", a=np.zeros(3))
        (w.path / "scan" / "000001.npz").mkdir()  # the background write of the next shard cannot open its file
        w.write_npz("scan", "000001", a=np.zeros(3))  # returns: the failure surfaces at commit
    with pytest.raises(ShardError):
        open_shards(out)


@pytest.mark.parametrize(("values", "type_"), [
    (np.arange(5, dtype=np.int64), pa.int64()),
    (np.arange(5, dtype=np.uint16), pa.uint16()),
    (np.linspace(0, 1, 5).astype(np.float32), pa.float32()),
    (np.array([True, False, True, True, False, False, True, False, True]), pa.bool_()),
    (np.arange(10, dtype=np.int64)[::2], pa.int64()),  # strided
    (np.arange(5, dtype=np.int32), pa.int64()),  # another dtype: converted by pa.array
    ([1, 2, 3], pa.uint8()), ([0.5, float("nan")], pa.float64()), ([True, False], pa.bool_()),
    ([b"ab", b"", b"\x00\xff"], pa.binary()), (["a", "", "é"], pa.string()),
    ([1, None, 3], pa.int64()),  # a null: pa.array
])
def test_arrow_array_equals_pa_array(values: object, type_: pa.DataType) -> None:
    from pipeline.shards import arrow_array

    got = arrow_array(values, type_)
    want = pa.array(values, type=type_)
    assert got.type == type_ and got.to_pylist() == pytest.approx(want.to_pylist(), nan_ok=True)


def test_arrow_array_keeps_pa_array_checks() -> None:
    from pipeline.shards import arrow_array

    with pytest.raises(pa.ArrowInvalid):
        arrow_array(np.array([70_000], dtype=np.int64), pa.uint16())  # out of range
    with pytest.raises((pa.ArrowInvalid, pa.ArrowTypeError)):
        arrow_array([1.5], pa.int64())  # a float would be truncated


def test_writing_tables_does_not_import_pandas(tmp_path: Path) -> None:
    """pa.array's first call imports pandas (0.5 s per stage command); the shard writer avoids it."""
    code = textwrap.dedent(f"""
        import sys
        import numpy as np
        import pyarrow as pa
        from pipeline.shards import ShardWriter
        schema = pa.schema([("t", pa.int64()), ("ok", pa.bool_()), ("data", pa.binary()), ("name", pa.string())])
        with ShardWriter({str(tmp_path / "out")!r}, "test", {{}}) as w:
            w.table("a", schema).append({{"t": np.arange(3), "ok": np.ones(3, bool), "data": [b"x"] * 3,
                                          "name": ["n"] * 3}})
            w.table("empty", schema)
            w.write_npz("s", "000000", a=np.zeros(2))
        assert "pandas" not in sys.modules, "pandas imported"
    """)
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO_ROOT)


def test_cd_parts_use_the_encodings_their_schema_names(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    _write(tmp_path / "out")
    part = pq.ParquetFile(tmp_path / "out" / "cam" / "cd" / "part-00000.parquet")
    encodings = {part.metadata.row_group(0).column(i).path_in_schema: part.metadata.row_group(0).column(i).encodings
                 for i in range(part.metadata.num_columns)}
    expected = {"t_us": "DELTA_BINARY_PACKED", "x": "BYTE_STREAM_SPLIT", "y": "BYTE_STREAM_SPLIT",
                "p": "DELTA_BINARY_PACKED"}
    for column, encoding in expected.items():
        assert encoding in encodings[column] and "RLE_DICTIONARY" not in encodings[column], (column, encodings)
    assert part.read().equals(pa.Table.from_pydict(_events(1_000), schema=EVENTS_CD))
