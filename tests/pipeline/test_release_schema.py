"""Release schema: the repo's YAML holds Appendix B; the validator names each violation once, with its dataset."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import h5py
import hdf5plugin
import numpy as np
import pytest

from pipeline.errors import ConfigError
from pipeline.release_schema import (
    DatasetSpec,
    FileSpec,
    describe,
    load_release_schema,
    validate_file,
    validate_release,
)

SCHEMA = load_release_schema()
# small, distinct lengths per shape symbol, so a length bound to the wrong symbol shows
SYMBOL_LENGTHS = {"N": 3, "M": 5, "E": 7, "K": 4, "F": 6, "P": 8, "H": 4, "W": 5, "R": 2, "*": 9}


def _shape(spec: DatasetSpec) -> tuple[int, ...]:
    return tuple(axis if isinstance(axis, int) else SYMBOL_LENGTHS.get(axis, 2) for axis in spec.shape)


def _write_dataset(h5: h5py.File, spec: DatasetSpec) -> None:
    shape = _shape(spec)
    if spec.dtype == "string":
        h5.create_dataset(spec.path, data="{}", dtype=h5py.string_dtype())
    elif spec.compression is not None and spec.compression.filter == "blosc2_zstd_5":
        chunks = tuple(c if isinstance(c, int) else SYMBOL_LENGTHS[c] for c in spec.compression.chunks or shape)
        h5.create_dataset(
            spec.path,
            data=np.zeros(shape, spec.dtype),
            chunks=chunks,
            maxshape=(None,) * len(shape),
            compression=hdf5plugin.Blosc2(cname="zstd", clevel=5),
        )
    else:
        h5.create_dataset(spec.path, data=np.zeros(shape, spec.dtype))


def _write_conforming(path: Path, spec: FileSpec) -> Path:
    """A file with only the required datasets and attributes of `spec`."""
    with h5py.File(path, "w") as h5:
        for ds_spec in spec.datasets.values():
            if ds_spec.required:
                _write_dataset(h5, ds_spec)
        for owner, attrs in spec.attrs.items():
            if owner in h5:
                for name, attr in attrs.items():
                    h5[owner].attrs[name] = 1.0 if attr.kind == "number" else "x"
    return path


@pytest.fixture
def release_dir(tmp_path: Path) -> Path:
    for name, spec in SCHEMA.files.items():
        _write_conforming(tmp_path / name, spec)
    return tmp_path


def test_repo_schema_lists_appendix_b_datasets() -> None:
    data, events = SCHEMA.files["data.h5"].datasets, SCHEMA.files["events.h5"].datasets
    assert (data["vectornav/t"].dtype, data["vectornav/t"].unit) == ("float64", "s")
    accel = data["ouster/accel"]
    assert (accel.dtype, accel.unit, accel.shape) == ("float32", "g", ("K", 3))
    assert data["ouster/ang_vel"].unit == "deg/s"
    assert (events["ev/left/t"].dtype, events["ev/left/t"].unit) == ("uint64", "us")
    assert events["ev/left/x"].compression is not None
    assert (events["ev/left/x"].compression.filter, events["ev/left/x"].compression.chunks) == (
        "blosc2_zstd_5",
        (500000,),
    )
    assert SCHEMA.files["rgb_left_rect_depth.h5"].datasets["depth_cm"].dtype == "uint16"
    assert data["car/speed"].unit == "mph"
    assert data["calib/imgl_T_imgr"].shape == (4, 4) and not data["calib/imgl_T_imgr"].required
    assert data["calib/imgl_T_imgr"].dtype == "float64"
    assert data["gps/data"].shape == ("N", 7)
    optional = {spec.path for spec in (*data.values(), *events.values()) if not spec.required}
    assert {"ev/right/x", "img/right/t", "infrared/t", "ouster/hf_odom/t", "gps/velocity_enu"} <= optional
    assert {"car/radar/track_6/t", "fused_traj/t"} <= optional
    assert {"vectornav/t", "img/left/t", "ouster/t", "gps/t", "ev/left/t"}.isdisjoint(optional)
    assert set(SCHEMA.files["flow.h5"].attrs["/"]) == {"flow_gap", "flow_scale", "flow_invalid", "n_scans"}
    assert "confidence_tier" in SCHEMA.files["data.h5"].attrs["fused_traj"]
    assert set(SCHEMA.files["data.h5"].ours) == {
        "ouster/column_t",
        "octo/trajectory/t",
        "octo/trajectory/world_T_body",
        "octo/clock_qa",
    }
    assert [(name, spec.required) for name, spec in SCHEMA.files.items()] == [
        ("data.h5", True),
        ("events.h5", True),
        ("rgb_left_rect_depth.h5", False),
        ("flow.h5", False),
    ]


def test_files_built_to_the_schema_have_no_problem(release_dir: Path) -> None:
    with h5py.File(release_dir / "events.h5", "r") as h5:
        assert h5["ev/left/x"].id.get_create_plist().get_filter(0)[0] == hdf5plugin.BLOSC2_ID
    assert validate_release(release_dir, SCHEMA) == {name: [] for name in SCHEMA.files}


def _replace(path: str, data: np.ndarray) -> Callable[[h5py.File], None]:
    def mutate(h5: h5py.File) -> None:
        del h5[path]
        h5[path] = data

    return mutate


def _delete(path: str) -> Callable[[h5py.File], None]:
    def mutate(h5: h5py.File) -> None:
        del h5[path]

    return mutate


def _delete_attr(owner: str, name: str) -> Callable[[h5py.File], None]:
    def mutate(h5: h5py.File) -> None:
        del h5[owner].attrs[name]

    return mutate


VIOLATIONS = {
    "missing required dataset": ("data.h5", _delete("vectornav/ang_vel"), ["vectornav/ang_vel", "missing"]),
    "wrong dtype": (
        "data.h5",
        _replace("vectornav/accel", np.zeros((5, 3))),
        ["vectornav/accel", "float64", "float32"],
    ),
    "not a string": ("data.h5", _replace("ouster/metadata_json", np.int32(1)), ["ouster/metadata_json", "string"]),
    "wrong fixed dim": ("data.h5", _replace("calib/evl_T_imgl", np.zeros((4, 3))), ["calib/evl_T_imgl", "axis 1"]),
    "wrong rank": ("data.h5", _replace("ouster/t", np.zeros((3, 2))), ["ouster/t", "rank 2"]),
    "inconsistent symbol": (
        "data.h5",
        _replace("vectornav/ang_vel", np.zeros((6, 3), np.float32)),
        ["vectornav/ang_vel", "M = 6", "vectornav/t", "M = 5"],
    ),
    "missing required attribute": (
        "rgb_left_rect_depth.h5",
        _delete_attr("/", "depth_scale_cm"),
        ["'depth_scale_cm'", "missing"],
    ),
    "wrong attribute kind": (
        "flow.h5",
        lambda h5: h5.attrs.__setitem__("flow_scale", "eight"),
        ["'flow_scale'", "string", "number"],
    ),
    "required file missing": ("events.h5", None, ["events.h5", "required file is missing"]),
}


@pytest.mark.parametrize("kind", VIOLATIONS)
def test_each_violation_is_reported_once_naming_the_dataset(release_dir: Path, kind: str) -> None:
    name, mutate, expected = VIOLATIONS[kind]
    if mutate is None:
        (release_dir / name).unlink()
    else:
        with h5py.File(release_dir / name, "a") as h5:
            mutate(h5)
    report = validate_release(release_dir, SCHEMA)
    assert {other: problems for other, problems in report.items() if other != name} == {
        other: [] for other in SCHEMA.files if other != name
    }
    [problem] = report[name]
    assert problem.startswith(str(release_dir / name))
    for text in expected:
        assert text in problem


def test_optional_datasets_may_be_absent_but_are_checked_when_present(release_dir: Path) -> None:
    spec = SCHEMA.files["data.h5"]
    path = release_dir / "data.h5"
    with h5py.File(path, "a") as h5:
        assert "img/right/t" not in h5
        h5["img/right/t"] = np.zeros(6, np.float32)
    [problem] = validate_file(path, spec)
    assert "img/right/t" in problem and "float32" in problem


def test_ours_are_checked_only_when_included(release_dir: Path) -> None:
    path = release_dir / "data.h5"
    with h5py.File(path, "a") as h5:
        h5["ouster/column_t"] = np.zeros((4, 5))  # ouster/t has N = 3
    spec = SCHEMA.files["data.h5"]
    [problem] = validate_file(path, spec)
    assert "ouster/column_t" in problem and "ouster/t" in problem
    assert validate_file(path, spec, include_ours=False) == []


def test_a_file_that_is_not_hdf5_is_one_problem(tmp_path: Path) -> None:
    path = tmp_path / "data.h5"
    path.write_text("not an HDF5 file\n")
    [problem] = validate_file(path, SCHEMA.files["data.h5"])
    assert problem.startswith(f"{path}: cannot be opened as HDF5")


def test_describe_is_a_markdown_table() -> None:
    lines = describe(SCHEMA.files["data.h5"]).splitlines()
    assert lines[:2] == ["| dataset | dtype | shape | unit | meaning |", "|---|---|---|---|---|"]
    assert "| `vectornav/accel` | float32 | (M, 3) | m/s^2 | bias-compensated linear acceleration |" in lines
    assert any(line.startswith("| `ouster/column_t` |") and "(ours, optional)" in line for line in lines)
    assert len(lines) == 2 + len(SCHEMA.files["data.h5"].datasets) + len(SCHEMA.files["data.h5"].ours)


VALID_DATASET = "{dtype: float64, shape: [M], unit: s, meaning: time, required: true}"


@pytest.mark.parametrize(
    ("dataset_yaml", "key"),
    [
        ("{dtyp: float64, shape: [M], unit: s, meaning: time, required: true}", "'dtyp'"),
        ("{dtype: float65, shape: [M], unit: s, meaning: time, required: true}", "vectornav/t.dtype"),
        ("{dtype: float64, shape: [3x], unit: s, meaning: time, required: true}", "vectornav/t.shape[0]"),
        ("{dtype: float64, shape: [0], unit: s, meaning: time, required: true}", "vectornav/t.shape[0]"),
        ("{dtype: float64, shape: [M], unit: s, meaning: time}", "'required'"),
        ("{dtype: float64, shape: [M], unit: s, meaning: time, required: true, path: x}", "'path'"),
    ],
)
def test_a_malformed_schema_names_the_file_and_the_key(tmp_path: Path, dataset_yaml: str, key: str) -> None:
    path = tmp_path / "schema.yaml"
    path.write_text(f"files:\n  data.h5:\n    required: true\n    datasets:\n      vectornav/t: {dataset_yaml}\n")
    with pytest.raises(ConfigError) as err:
        load_release_schema(path)
    assert str(path) in str(err.value) and key in str(err.value)


def test_ours_must_be_optional_and_belong_to_a_file(tmp_path: Path) -> None:
    path = tmp_path / "schema.yaml"
    files = f"files:\n  data.h5:\n    required: true\n    datasets:\n      vectornav/t: {VALID_DATASET}\n"
    path.write_text(files + f"ours:\n  data.h5:\n    octo/t: {VALID_DATASET}\n")
    with pytest.raises(ConfigError, match=r"ours\.data\.h5\.octo/t\.required"):
        load_release_schema(path)
    path.write_text(files + f"ours:\n  events.h5:\n    octo/t: {VALID_DATASET.replace('true', 'false')}\n")
    with pytest.raises(ConfigError, match=r"'events\.h5' is not a file"):
        load_release_schema(path)
    path.write_text(files)
    assert load_release_schema(path).files["data.h5"].datasets["vectornav/t"].shape == ("M",)
