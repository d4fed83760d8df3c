"""Shard store: a stage's output directory of Parquet (zstd) and NPZ shards, completed by `_manifest.json`.

Writing is staged: everything goes into a hidden sibling directory `.<name>.partial-<pid>`; on success the
manifest is written last (temp file + rename) and the staging directory is renamed onto the final path. A writer
that dies leaves only a `.partial` directory, which no reader opens and the next writer deletes. A directory
without a valid manifest, or with a schema version this code does not know, is refused with the reason.

Tables are appended in batches and flushed to `part-NNNNN.parquet` files of at most `rows_per_part` rows, so
memory stays bounded whatever the stream length. Same inputs give byte-identical files (no timestamps inside).

File writes (Parquet parts, NPZ shards) run on one background thread, so that encoding, compression and disk
I/O (which release the GIL) overlap the stage's own work on a second core; at most `MAX_PENDING_WRITES` are in
flight (bounded memory), a failed write is raised by the next write call or at commit, and the manifest is
written (and fsynced) only after every file write has returned. Data files are not fsynced one by one: a
killed or crashed writer leaves only a `.partial` directory whatever the timing, and the per-file fsync cost
2 s of the mini decode's 5 s (97 MB of LiDAR shards on this disk); durability across a power cut is the file
system's. Arrays handed to `TableWriter.append` must not be modified afterwards (as before: pending rows keep
referring to them); `write_npz` copies what it defers.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import ShardError
from pipeline.version import code_version
from schemas.shards import KNOWN_SCHEMA_VERSIONS, PARQUET_ENCODING, SCHEMA_VERSION

MANIFEST_NAME = "_manifest.json"
DEFAULT_ROWS_PER_PART = 1_000_000
MAX_PENDING_WRITES = 8  # background file writes in flight (each at most a part or a shard)


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with tmp.open("wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_file(path: Path, data: bytes | memoryview) -> None:
    """Write a file inside the staging directory (made atomic as a whole by the commit rename)."""
    with path.open("wb") as f:
        f.write(data)


def _write_parquet(table: pa.Table, path: Path) -> None:
    """zstd; dictionary encoding except for columns whose schema field names a Parquet encoding."""
    encodings = {f.name: f.metadata[PARQUET_ENCODING].decode() for f in table.schema
                 if f.metadata and PARQUET_ENCODING in f.metadata}
    dictionary: bool | list[str] = [n for n in table.column_names if n not in encodings] if encodings else True
    pq.write_table(table, path, compression="zstd", write_statistics=True, use_dictionary=dictionary,
                   column_encoding=encodings or None)


def _write_npz(path: Path, compressed: bool, arrays: dict[str, np.ndarray | np.generic]) -> None:
    buf = io.BytesIO()
    save: Callable[..., None] = np.savez_compressed if compressed else np.savez
    save(buf, **arrays)
    _write_file(path, buf.getbuffer())


def _fixed_width(type_: pa.DataType) -> bool:
    return pa.types.is_integer(type_) or pa.types.is_floating(type_) or pa.types.is_boolean(type_)


def arrow_array(values: Any, type_: pa.DataType) -> pa.Array | pa.ChunkedArray:
    """`values` (numpy array, Arrow array or sequence) as an Arrow array of `type_`.

    A 1-D numpy array of exactly the type's numpy dtype (or Python numbers that convert to it exactly) goes in
    through its buffer, and a list of bytes (binary) or str (string) through offsets and one data buffer, not
    through `pa.array`: the first `pa.array` call of a process imports pandas (0.5 s of every stage command that
    writes a table, a sixth of a mini decode); rows of a fixed-size list (covariances) as one flat child array.
    Anything else (other dtypes, nulls, lists, structs) goes through
    `pa.array` and a safe cast (an out-of-range or truncating conversion raises ArrowInvalid).
    """
    if isinstance(values, pa.Array | pa.ChunkedArray):
        return values if values.type == type_ else values.cast(type_, safe=True)
    if pa.types.is_fixed_size_list(type_) and isinstance(values, list | tuple):
        flat = _fixed_rows(values, type_.list_size)
        if flat is not None:
            return pa.FixedSizeListArray.from_arrays(arrow_array(flat, type_.value_type), type_.list_size)
    if (pa.types.is_binary(type_) or pa.types.is_string(type_)) and isinstance(values, list | tuple):
        blobs = _blobs(values, pa.types.is_string(type_))
        if blobs is not None:
            offsets = np.zeros(len(blobs) + 1, dtype=np.int32)
            np.cumsum([len(b) for b in blobs], out=offsets[1:])
            data = pa.py_buffer(b"".join(blobs))
            return pa.Array.from_buffers(type_, len(blobs), [None, pa.py_buffer(offsets), data])
    if _fixed_width(type_):
        want = np.dtype(type_.to_pandas_dtype())
        arr = values if isinstance(values, np.ndarray) else _exact_numbers(values, want)
        if arr is not None and arr.ndim == 1 and arr.dtype == want:
            if want == np.bool_:
                buf = pa.py_buffer(np.packbits(arr, bitorder="little"))
            else:
                buf = pa.py_buffer(np.ascontiguousarray(arr))
            return pa.Array.from_buffers(type_, len(arr), [None, buf])
    inferred = pa.array(values)  # then a safe cast: pa.array(values, type=) truncates floats into ints silently
    return inferred if inferred.type == type_ else inferred.cast(type_, safe=True)


def _blobs(values: list[Any] | tuple[Any, ...], text: bool) -> list[bytes] | None:
    """The values as bytes (str encoded as UTF-8 when `text`), or None if one is of another type or the total
    exceeds int32 offsets."""
    kind = str if text else bytes
    if not all(type(v) is kind for v in values):
        return None
    blobs = [v.encode() for v in values] if text else list(values)
    return blobs if sum(len(b) for b in blobs) < 2**31 else None


def _fixed_rows(values: list[Any] | tuple[Any, ...], size: int) -> np.ndarray | None:
    """Rows of `size` numbers each (numpy arrays or sequences: a message's covariance) as one flat 1-D array, or
    None when a row has another length or is not numeric."""
    try:
        arr = np.asarray(values)
    except (TypeError, ValueError):  # rows of different lengths
        return None
    if arr.ndim != 2 or arr.shape[1] != size or arr.dtype.kind not in "biuf":
        return None
    return arr.reshape(-1)


def _exact_numbers(values: Any, want: np.dtype) -> np.ndarray | None:
    """A sequence of Python numbers as a `want` array when every value converts exactly, else None."""
    try:
        arr = np.asarray(values)
    except (TypeError, ValueError):
        return None
    if arr.ndim != 1 or arr.dtype.kind not in "biuf" or (arr.dtype.kind == "f" and want.kind in "biu"):
        return None
    if arr.dtype.kind != "b" and want.kind == "b":
        return None
    try:
        converted = arr.astype(want)
    except (OverflowError, ValueError):
        return None
    return converted if np.array_equal(converted, arr) else None


def arrow_table(columns: Mapping[str, Any], schema: pa.Schema) -> pa.Table:
    """A table of `schema` from name -> column (every schema field; see `arrow_array`)."""
    return pa.Table.from_arrays([arrow_array(columns[f.name], f.type) for f in schema], schema=schema)


class BackgroundWrites:
    """File writes on one background thread, at most `max_pending` in flight; errors surface in the caller.

    `submit` blocks while `max_pending` writes are queued (so memory stays bounded) and raises the error of a
    write that failed; `wait` blocks until every submitted write is done and raises the first failure.
    """

    def __init__(self, max_pending: int = MAX_PENDING_WRITES) -> None:
        self.max_pending = max_pending
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="shard-write")
        self._pending: deque[Future[None]] = deque()

    def submit(self, fn: Callable[..., None], *args: Any) -> None:
        """Queue `fn(*args)`."""
        while self._pending and (self._pending[0].done() or len(self._pending) >= self.max_pending):
            self._pending.popleft().result()
        self._pending.append(self._pool.submit(fn, *args))

    def wait(self) -> None:
        """Block until every queued write is done; raises the first failure."""
        while self._pending:
            self._pending.popleft().result()

    def close(self) -> None:
        """Wait for the writes (ignoring their failures: the caller is already failing) and stop the thread."""
        for future in self._pending:
            future.exception()
        self._pending.clear()
        self._pool.shutdown(wait=True)


class TableWriter:
    """Appends record batches of one stream to Parquet parts of bounded size (zstd, fixed schema).

    `writes`: where the part files are written (a `BackgroundWrites`); None writes them in the caller.
    """

    def __init__(self, directory: Path, schema: pa.Schema, rows_per_part: int,
                 writes: BackgroundWrites | None = None) -> None:
        self.directory = directory
        self.writes = writes
        self.schema = schema
        self.rows_per_part = rows_per_part
        self.rows = 0
        self.parts: list[str] = []
        self._pending: list[pa.Table] = []
        self._pending_rows = 0
        directory.mkdir(parents=True, exist_ok=True)

    def append(self, columns: Mapping[str, Any] | pa.Table) -> None:
        """Append rows given as a table or a mapping of column name -> 1-D array (cast to the schema)."""
        names = set(columns.column_names if isinstance(columns, pa.Table) else columns)
        missing = set(self.schema.names) - names
        extra = names - set(self.schema.names)
        if missing or extra:
            raise ShardError(
                f"{self.directory}: rows do not match the stream schema (missing {sorted(missing)}, "
                f"unexpected {sorted(extra)}); fix the stage code that builds them"
            )
        if isinstance(columns, pa.Table):
            table = columns.select(self.schema.names).cast(self.schema, safe=True)
        else:
            table = arrow_table(columns, self.schema)
        if table.num_rows == 0:
            return
        self._pending.append(table)
        self._pending_rows += table.num_rows
        while self._pending_rows >= self.rows_per_part:
            self._flush(self.rows_per_part)

    def _flush(self, n_rows: int) -> None:
        table = pa.concat_tables(self._pending)
        head, rest = table.slice(0, n_rows), table.slice(n_rows)
        name = f"part-{len(self.parts):05d}.parquet"
        if self.writes is None:
            _write_parquet(head, self.directory / name)
        else:
            self.writes.submit(_write_parquet, head, self.directory / name)
        self.parts.append(name)
        self.rows += head.num_rows
        self._pending = [rest] if rest.num_rows else []
        self._pending_rows = rest.num_rows

    def _empty_table(self) -> pa.Table:
        """A table of the schema with no rows (`Schema.empty_table` would import pandas)."""
        return pa.Table.from_batches([], schema=self.schema)

    def close(self) -> None:
        """Flush the remaining rows (an empty stream still gets one empty part, so its schema is on disk)."""
        if self._pending_rows or not self.parts:
            self._pending = self._pending or [self._empty_table()]
            self._flush(self._pending_rows)


@dataclass
class _StreamRecord:
    kind: str
    files: list[str] = field(default_factory=list)
    rows: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class ShardPart:
    """What a forked child process wrote into its parent's staging directory: its streams (files on disk) and
    warnings, for the parent's `ShardWriter.merge_part` (see `ShardWriter.start_part`)."""

    streams: dict[str, _StreamRecord]
    warnings: list[str]


class ShardWriter:
    """Writes one stage output directory atomically; see the module docstring.

    Args:
        out_dir: the final output directory (replaced when the writer completes).
        stage: stage name recorded in the manifest.
        params: the stage parameters as a JSON-able mapping (hashed into the manifest).
        inputs: input shard directories (their manifests' SHA-256 go into the manifest) or input files.
    """

    def __init__(
        self,
        out_dir: str | Path,
        stage: str,
        params: Mapping[str, Any],
        inputs: Mapping[str, str | Path] | None = None,
        rows_per_part: int = DEFAULT_ROWS_PER_PART,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.stage = stage
        self.params = dict(params)
        self.inputs = {k: Path(v) for k, v in (inputs or {}).items()}
        self.rows_per_part = rows_per_part
        self.staging = self.out_dir.with_name(f".{self.out_dir.name}.partial-{os.getpid()}")
        self.streams: dict[str, _StreamRecord] = {}
        self.warnings: list[str] = []
        self.qa: dict[str, Any] = {}
        self._tables: dict[str, TableWriter] = {}
        self._writes: BackgroundWrites | None = None

    def __enter__(self) -> ShardWriter:
        self.out_dir.parent.mkdir(parents=True, exist_ok=True)
        for stale in self.out_dir.parent.glob(f".{self.out_dir.name}.partial-*"):
            shutil.rmtree(stale, ignore_errors=True)
        self.staging.mkdir()
        self._writes = BackgroundWrites()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        writes, self._writes = self._writes, None
        if exc_type is None:
            try:
                self._commit(writes)
            finally:
                if writes is not None:
                    writes.close()
        else:
            if writes is not None:
                writes.close()
            shutil.rmtree(self.staging, ignore_errors=True)

    @property
    def path(self) -> Path:
        """Where files are staged now (stage code writes extra files, e.g. videos, below this directory)."""
        return self.staging

    def _stream(self, name: str, kind: str) -> _StreamRecord:
        rec = self.streams.setdefault(name, _StreamRecord(kind))
        if rec.kind != kind:
            raise ShardError(f"stream {name!r} written as both {rec.kind} and {kind}")
        return rec

    def table(self, stream: str, schema: pa.Schema) -> TableWriter:
        """The Parquet writer of `stream` (a sub-directory such as ``event_camera_0/cd``), created on first use."""
        if stream not in self._tables:
            self._stream(stream, "parquet")
            self._tables[stream] = TableWriter(self.staging / stream, schema, self.rows_per_part, self._writes)
        return self._tables[stream]

    def write_npz(self, stream: str, name: str, compressed: bool = False, **arrays: np.ndarray | np.generic) -> None:
        """Write one NPZ shard `<stream>/<name>.npz` (deflate members when `compressed`; deterministic bytes)."""
        rec = self._stream(stream, "npz")
        directory = self.staging / stream
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / f"{name}.npz"
        if self._writes is None:
            _write_npz(path, compressed, arrays)
        elif compressed:  # deflate in the background, on copies (the caller may reuse its buffers)
            self._writes.submit(_write_npz, path, True, {k: np.array(v, copy=True) for k, v in arrays.items()})
        else:  # the archive bytes are built here (a copy anyway); only the disk write is deferred
            buf = io.BytesIO()
            save: Callable[..., None] = np.savez
            save(buf, **arrays)
            self._writes.submit(_write_file, path, buf.getbuffer())
        rec.files.append(f"{name}.npz")

    def wait_for_writes(self) -> None:
        """Block until every file written so far is on disk (before reading one back from `path`)."""
        if self._writes is not None:
            self._writes.wait()

    def add_file(self, stream: str, relpath: str, kind: str = "file") -> Path:
        """Register a file that stage code writes itself under the staging directory; returns its path."""
        rec = self._stream(stream, kind)
        rec.files.append(relpath)
        path = self.staging / stream / relpath
        path.parent.mkdir(parents=True, exist_ok=True)
        return path

    def count(self, stream: str, key: str, n: int = 1) -> None:
        """Add `n` to counter `key` of `stream` (e.g. messages, malformed, skipped)."""
        counts = self.streams.setdefault(stream, _StreamRecord("info")).counts
        counts[key] = counts.get(key, 0) + int(n)

    def set_info(self, stream: str, **info: Any) -> None:
        """Record JSON-able facts about `stream` (type, time range, rate, gaps...)."""
        self.streams.setdefault(stream, _StreamRecord("info")).info.update(info)

    def warn(self, message: str) -> None:
        """Record a warning in the manifest."""
        self.warnings.append(message)

    def start_part(self) -> None:
        """In a child process forked from the stage inside this writer's context: write the child's own streams
        into the same staging directory, on the child's own write thread (threads do not survive a fork), and
        record nothing of the parent's. End with `finish_part`; the parent merges it with `merge_part`."""
        self.streams, self.warnings, self.qa, self._tables = {}, [], {}, {}
        self._writes = BackgroundWrites()

    def finish_part(self) -> ShardPart:
        """Close the child's tables and wait until its files are on disk; what the parent merges."""
        self._close_tables()
        if self._writes is not None:
            self._writes.wait()
            self._writes.close()
            self._writes = None
        return ShardPart(self.streams, self.warnings)

    def merge_part(self, part: ShardPart) -> None:
        """Adopt a child's streams and warnings (`start_part`); a stream both wrote is an error."""
        both = sorted(set(part.streams) & set(self.streams))
        if both:
            raise ShardError(f"streams {both} written by two processes; each stream must have one writer")
        self.streams.update(part.streams)
        self.warnings.extend(part.warnings)

    def _close_tables(self) -> None:
        for name, writer in self._tables.items():
            writer.close()
            rec = self.streams[name]
            rec.files, rec.rows = list(writer.parts), writer.rows

    def _commit(self, writes: BackgroundWrites | None) -> None:
        self._close_tables()
        if writes is not None:
            writes.wait()  # every part and shard on disk before the manifest says the output is complete
        manifest = {
            "schema_version": SCHEMA_VERSION,
            "stage": self.stage,
            "code_version": code_version(),
            "params_hash": params_hash(self.params),
            "params": self.params,
            "inputs": {k: input_hash(v) for k, v in sorted(self.inputs.items())},
            "streams": {
                k: {"kind": r.kind, "files": r.files, "rows": r.rows, "counts": r.counts, "info": r.info}
                for k, r in sorted(self.streams.items())
            },
            "qa": self.qa,
            "warnings": self.warnings,
        }
        data = json.dumps(manifest, indent=2, sort_keys=True, default=_json_default).encode()
        _atomic_write_bytes(self.staging / MANIFEST_NAME, data)
        if self.out_dir.exists():
            shutil.rmtree(self.out_dir)
        os.replace(self.staging, self.out_dir)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot store {type(value).__name__} in a manifest")


def params_hash(params: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of a stage's parameters."""
    text = json.dumps(params, sort_keys=True, separators=(",", ":"), default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()


def input_hash(path: Path) -> str:
    """Hash of an input: the SHA-256 of a shard directory's manifest, or of a file's bytes."""
    if path.is_dir():
        manifest = path / MANIFEST_NAME
        if manifest.is_file():
            return sha256_file(manifest)
        digest = hashlib.sha256()
        for child in sorted(p for p in path.rglob("*") if p.is_file()):
            digest.update(str(child.relative_to(path)).encode())
            digest.update(sha256_file(child).encode())
        return digest.hexdigest()
    if path.is_file():
        return sha256_file(path)
    raise ShardError(f"input {path} does not exist; run the stage that produces it first")


class ShardSet:
    """A completed stage output directory, validated on open (see `open_shards`)."""

    def __init__(self, directory: Path, manifest: dict[str, Any]) -> None:
        self.directory = directory
        self.manifest = manifest

    @property
    def streams(self) -> dict[str, dict[str, Any]]:
        """Stream name -> its manifest record (kind, files, rows, counts, info)."""
        return self.manifest["streams"]

    def _record(self, stream: str) -> dict[str, Any]:
        if stream not in self.streams:
            raise ShardError(
                f"{self.directory}: no stream {stream!r}; it has {sorted(self.streams)}. "
                "Check the stream name or rerun the producing stage."
            )
        return self.streams[stream]

    def parquet_files(self, stream: str) -> list[Path]:
        """The Parquet parts of `stream`, in order."""
        rec = self._record(stream)
        return [self.directory / stream / f for f in rec["files"]]

    def read_table(self, stream: str, columns: list[str] | None = None) -> pa.Table:
        """The whole stream as one table (use `iter_batches` for streams that may not fit in memory)."""
        tables = [pq.read_table(p, columns=columns) for p in self.parquet_files(stream)]
        return pa.concat_tables(tables)

    def iter_batches(
        self, stream: str, columns: list[str] | None = None, batch_rows: int = 1 << 20
    ) -> Iterator[pa.RecordBatch]:
        """Record batches of `stream` in order, at most `batch_rows` rows each (bounded memory)."""
        for path in self.parquet_files(stream):
            yield from pq.ParquetFile(path).iter_batches(batch_size=batch_rows, columns=columns)

    def npz(self, stream: str, name: str) -> dict[str, np.ndarray]:
        """Arrays of NPZ shard `<stream>/<name>.npz`."""
        rec = self._record(stream)
        if f"{name}.npz" not in rec["files"]:
            raise ShardError(f"{self.directory}/{stream}: no NPZ shard {name!r} in the manifest")
        with np.load(self.directory / stream / f"{name}.npz") as data:
            return {k: data[k] for k in data.files}

    def file(self, stream: str, relpath: str) -> Path:
        """Path of a registered non-tabular file (e.g. a video) of `stream`."""
        rec = self._record(stream)
        if relpath not in rec["files"]:
            raise ShardError(f"{self.directory}/{stream}: no file {relpath!r} in the manifest")
        return self.directory / stream / relpath


def open_shards(directory: str | Path, stage: str | None = None) -> ShardSet:
    """Open a completed stage output; refuses (ShardError, with the reason) anything incomplete or unknown."""
    directory = Path(directory)
    manifest_path = directory / MANIFEST_NAME
    if not directory.is_dir():
        raise ShardError(f"{directory}: no such shard directory; run the stage that produces it first")
    if not manifest_path.is_file():
        raise ShardError(
            f"{directory}: no {MANIFEST_NAME}, so the output is incomplete (its writer did not finish); "
            "rerun the stage that produces it"
        )
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ShardError(
            f"{manifest_path}: not valid JSON ({err}); rerun the stage that produces it"
        ) from None
    version = manifest.get("schema_version") if isinstance(manifest, dict) else None
    if version not in KNOWN_SCHEMA_VERSIONS:
        raise ShardError(
            f"{manifest_path}: schema version {version!r} is not one this code reads "
            f"({sorted(KNOWN_SCHEMA_VERSIONS)}); rerun the producing stage with this version of octosense"
        )
    if stage is not None and manifest.get("stage") != stage:
        raise ShardError(f"{manifest_path}: written by stage {manifest.get('stage')!r}, expected {stage!r}")
    return ShardSet(directory, manifest)
