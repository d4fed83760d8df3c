"""The released OctoSense HDF5 layout (`schemas/release_schema.yaml`) loaded as data, and a validator for it.

The schema lists, per released file (`data.h5`, `events.h5`, `rgb_left_rect_depth.h5`, `flow.h5`), every dataset
by its full path with its dtype, shape, unit and meaning, the group attributes that must exist, and the datasets
our pipeline adds under new names (`ours`). `validate_file` checks one HDF5 file against a `FileSpec` and returns
one human-readable problem per violation; `validate_release` does it for a sequence directory.

Shapes are tuples of fixed lengths (int), symbols (str) and "*" (any length). A symbol is scoped to the HDF5 group
that holds the dataset: every dataset of `vectornav/` that uses `M` must have the same length there, while
`gps/`'s `M` is another length. Compression entries are hints for writers and are not checked.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import h5py
import hdf5plugin  # noqa: F401  (registers the Blosc2 and Zstd filters, so filtered datasets open)
import numpy as np

from pipeline.config import from_mapping, read_yaml
from pipeline.errors import ConfigError

DEFAULT_SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "release_schema.yaml"
FREE_LENGTH = "*"
ROOT_GROUP = "/"
_SYMBOL = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")

DType = Literal["float64", "float32", "int64", "int32", "int16", "uint64", "uint32", "uint16", "uint8", "string"]
AttrKind = Literal["number", "string"]


@dataclass(frozen=True)
class CompressionSpec:
    """How the reference writes a dataset: HDF5 filter (e.g. `blosc2_zstd_5`), chunk shape, shuffle."""

    filter: str
    chunks: tuple[str | int, ...] | None = None
    shuffle: Literal["bit", "byte", "none"] | None = None


@dataclass(frozen=True)
class DatasetSpec:
    """One dataset of a released file.

    Attributes:
        path: full path in the file, e.g. `vectornav/accel`.
        dtype: numpy dtype name, or `string` for an h5py string dataset.
        shape: per axis a fixed length (int), a symbol shared within the group (str) or "*".
        unit: unit of the values (`s`, `us`, `g`, `deg/s`, `mph`, ...), "" for none.
        meaning: one line saying what the values are.
        required: False for what exists only with some sensors, platforms or recordings.
        compression: the reference's filter and chunking, a hint for writers; None where none is stated.
    """

    path: str
    dtype: DType
    shape: tuple[str | int, ...]
    unit: str
    meaning: str
    required: bool
    compression: CompressionSpec | None = None

    @property
    def group(self) -> str:
        """The HDF5 group holding the dataset ("" for the root): the scope of its shape symbols."""
        return self.path.rpartition("/")[0]


@dataclass(frozen=True)
class AttrSpec:
    """One attribute of a group: `number` (numeric scalar or array) or `string`."""

    kind: AttrKind
    meaning: str
    required: bool


@dataclass(frozen=True)
class FileSpec:
    """One released file: its datasets by path, attributes by owner path ("/" = root) then name, and ours."""

    name: str
    required: bool
    datasets: dict[str, DatasetSpec]
    attrs: dict[str, dict[str, AttrSpec]]
    ours: dict[str, DatasetSpec] = field(default_factory=dict)


@dataclass(frozen=True)
class ReleaseSchema:
    """The whole released layout, by file name, and the YAML file it was loaded from."""

    source: Path
    files: dict[str, FileSpec]


@dataclass(frozen=True)
class _FileEntry:
    """A file's entry in the YAML (datasets are checked one by one, so errors name the dataset)."""

    required: bool
    datasets: dict[str, Any]
    attrs: dict[str, dict[str, AttrSpec]] = field(default_factory=dict)


@dataclass(frozen=True)
class _SchemaDocument:
    files: dict[str, _FileEntry]
    ours: dict[str, dict[str, Any]] = field(default_factory=dict)


def load_release_schema(path: Path | None = None) -> ReleaseSchema:
    """Load the release schema YAML (default: the repository's `schemas/release_schema.yaml`), strictly.

    Raises:
        ConfigError: the file is missing or not YAML, or a key is unknown, missing or of the wrong type; the
            message names the file and the key.
    """
    path = path or DEFAULT_SCHEMA_PATH
    where = f"{path}: release schema"
    document = from_mapping(_SchemaDocument, read_yaml(path), where)
    unknown = sorted(set(document.ours) - set(document.files))
    if unknown:
        raise ConfigError(f"{where}.ours: {unknown[0]!r} is not a file of `files` (known: {sorted(document.files)})")
    files = {
        name: FileSpec(
            name=name,
            required=entry.required,
            datasets=_datasets(entry.datasets, f"{where}.files.{name}.datasets"),
            attrs=entry.attrs,
            ours=_datasets(document.ours.get(name, {}), f"{where}.ours.{name}", ours=True),
        )
        for name, entry in document.files.items()
    }
    return ReleaseSchema(source=path, files=files)


def _datasets(entries: Mapping[str, Any], where: str, *, ours: bool = False) -> dict[str, DatasetSpec]:
    specs = {path: _dataset(path, entry, f"{where}.{path}") for path, entry in entries.items()}
    if ours and (required := [path for path, spec in specs.items() if spec.required]):
        raise ConfigError(f"{where}.{required[0]}.required: datasets of ours must be `required: false`")
    return specs


def _dataset(path: str, entry: Any, where: str) -> DatasetSpec:
    if not isinstance(entry, Mapping):
        raise ConfigError(f"{where}: expected a mapping of dataset fields, got {type(entry).__name__}")
    if "path" in entry:
        raise ConfigError(f"{where}: unknown key 'path' (a dataset's path is its key)")
    spec = from_mapping(DatasetSpec, {"path": path, **entry}, where)
    _check_lengths(spec.shape, f"{where}.shape")
    if spec.compression is not None and spec.compression.chunks is not None:
        _check_lengths(spec.compression.chunks, f"{where}.compression.chunks")
    return spec


def _check_lengths(lengths: tuple[str | int, ...], where: str) -> None:
    for axis, length in enumerate(lengths):
        if isinstance(length, int) and length < 1:
            raise ConfigError(f"{where}[{axis}]: a fixed length must be >= 1, got {length}")
        if isinstance(length, str) and length != FREE_LENGTH and not _SYMBOL.fullmatch(length):
            raise ConfigError(f"{where}[{axis}]: {length!r} is neither an identifier nor {FREE_LENGTH!r}")


def validate_file(h5_path: Path, spec: FileSpec, *, include_ours: bool = True) -> list[str]:
    """Problems of one HDF5 file against `spec`, one line each, naming the file and the dataset or group.

    Reported: a required dataset missing, a wrong dtype, a wrong rank or fixed length, a shape symbol bound to two
    lengths within one group, a required attribute missing or of the wrong kind. An absent optional dataset is
    fine; a present one is checked. A file that is not HDF5 gives one problem and no exception.
    """
    try:
        h5 = h5py.File(h5_path, "r")
    except OSError as err:
        return [f"{h5_path}: cannot be opened as HDF5 ({err})"]
    datasets = [*spec.datasets.values(), *(spec.ours.values() if include_ours else ())]
    bound: dict[tuple[str, str], tuple[str, int]] = {}
    with h5:
        problems = [problem for ds_spec in datasets for problem in _dataset_problems(h5, ds_spec, bound)]
        problems += _attr_problems(h5, spec.attrs)
    return [f"{h5_path}: {problem}" for problem in problems]


def _dataset_problems(h5: h5py.File, spec: DatasetSpec, bound: dict[tuple[str, str], tuple[str, int]]) -> list[str]:
    """Problems of one dataset; binds its shape symbols in `bound` ((group, symbol) -> (first path, length))."""
    obj = h5.get(spec.path)
    if obj is None:
        return [f"{spec.path}: required dataset is missing"] if spec.required else []
    if not isinstance(obj, h5py.Dataset):
        return [f"{spec.path}: is a {type(obj).__name__}, expected a {spec.dtype} dataset"]
    problems = [problem for problem in (_dtype_problem(obj.dtype, spec), _shape_problem(obj.shape, spec)) if problem]
    if len(obj.shape) == len(spec.shape):
        problems += _symbol_problems(obj.shape, spec, bound)
    return problems


def _dtype_problem(dtype: np.dtype[Any], spec: DatasetSpec) -> str | None:
    if spec.dtype == "string":
        is_string = h5py.check_string_dtype(dtype) is not None
        return None if is_string else f"{spec.path}: dtype {dtype} is not an HDF5 string, expected string"
    if dtype.newbyteorder("=") == np.dtype(spec.dtype):
        return None
    return f"{spec.path}: dtype {dtype}, expected {spec.dtype}"


def _shape_problem(shape: tuple[int, ...], spec: DatasetSpec) -> str | None:
    expected = _format_shape(spec.shape)
    if len(shape) != len(spec.shape):
        return f"{spec.path}: rank {len(shape)} (shape {shape}), expected rank {len(spec.shape)} {expected}"
    wrong = [
        f"axis {axis} is {length}, expected {want}"
        for axis, (length, want) in enumerate(zip(shape, spec.shape))
        if isinstance(want, int) and length != want
    ]
    return f"{spec.path}: shape {shape} does not match {expected}: {', '.join(wrong)}" if wrong else None


def _symbol_problems(
    shape: tuple[int, ...], spec: DatasetSpec, bound: dict[tuple[str, str], tuple[str, int]]
) -> list[str]:
    problems = []
    for length, symbol in zip(shape, spec.shape):
        if not isinstance(symbol, str) or symbol == FREE_LENGTH:
            continue
        first_path, first_length = bound.setdefault((spec.group, symbol), (spec.path, length))
        if first_length != length:
            problems.append(
                f"{spec.path}: {symbol} = {length} here but {symbol} = {first_length} in {first_path} "
                f"(datasets of group {spec.group or ROOT_GROUP!r} that use {symbol} must have the same length)"
            )
    return problems


def _attr_problems(h5: h5py.File, attrs: dict[str, dict[str, AttrSpec]]) -> list[str]:
    """Attribute problems; the attributes of an absent group are not checked (its datasets say if it is required)."""
    problems = []
    for owner, specs in attrs.items():
        obj = h5.get(owner)
        if obj is None:
            continue
        label = "root group /" if owner == ROOT_GROUP else owner
        for name, attr in specs.items():
            if name not in obj.attrs:
                if attr.required:
                    problems.append(f"{label}: required attribute {name!r} is missing")
            elif (kind := _attr_kind(obj.attrs[name])) != attr.kind:
                problems.append(f"{label}: attribute {name!r} is a {kind}, expected a {attr.kind}")
    return problems


def _attr_kind(value: Any) -> str:
    """`number` or `string` for what h5py returns for an attribute, else the numpy dtype's name."""
    if isinstance(value, str | bytes):
        return "string"
    dtype = np.asarray(value).dtype
    if dtype.kind in "iuf":
        return "number"
    return "string" if dtype.kind in "US" else f"{dtype} value"


def validate_release(directory: Path, schema: ReleaseSchema | None = None) -> dict[str, list[str]]:
    """Problems of every released file of a sequence directory, by file name ([] where it is fine).

    A missing required file (`data.h5`, `events.h5`) is one problem; a missing optional file is fine.
    """
    schema = schema or load_release_schema()
    report = {}
    for name, spec in schema.files.items():
        path = directory / name
        if path.exists():
            report[name] = validate_file(path, spec)
        else:
            report[name] = [f"{path}: required file is missing"] if spec.required else []
    return report


def _format_shape(shape: tuple[str | int, ...]) -> str:
    """A shape as Python writes tuples: `(M, 3)`, `(M,)`, `()`."""
    items = [str(length) for length in shape]
    return f"({items[0]},)" if len(items) == 1 else f"({', '.join(items)})"


def describe(spec: FileSpec) -> str:
    """A Markdown table of the file's datasets (then ours), for docs: dataset, dtype, shape, unit, meaning."""
    rows = ["| dataset | dtype | shape | unit | meaning |", "|---|---|---|---|---|"]
    tagged = [(ds, "") for ds in spec.datasets.values()] + [(ds, "ours") for ds in spec.ours.values()]
    for ds, origin in tagged:
        notes = ", ".join(note for note in (origin, "" if ds.required else "optional") if note)
        meaning = f"{ds.meaning} ({notes})" if notes else ds.meaning
        cells = [f"`{ds.path}`", ds.dtype, _format_shape(ds.shape), ds.unit, meaning.replace("|", "\\|")]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"
