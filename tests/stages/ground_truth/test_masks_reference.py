"""Extra per-frame masks (`stages.ground_truth.masks`) and the reference method's voxel-consistency filter
(`stages.ground_truth.reference.voxel_consistent`), on hand-made files and points."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import ConfigError, OctoError
from stages.ground_truth.masks import NoMasks, NpzMaskSource, mask_source
from stages.ground_truth.reference import voxel_consistent

SHAPE = (6, 8)


def _write(directory: Path, camera: str, frame: int, **arrays: np.ndarray) -> Path:
    path = directory / camera / f"frame_{frame:06d}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    return path


def _checker(shape: tuple[int, int] = SHAPE) -> np.ndarray:
    return (np.add.outer(np.arange(shape[0]), np.arange(shape[1])) % 3 == 0)


# --- masks -------------------------------------------------------------------------------------------------------


def test_npz_mask_is_read_from_the_cameras_zero_padded_frame_file(tmp_path: Path) -> None:
    """`<dir>/<camera>/frame_NNNNNN.npz` member `mask` comes back as (H,W) bool, pixel for pixel; another camera or
    another frame number has no mask."""
    m = _checker()
    _write(tmp_path, "cam0", 42, mask=m)
    _write(tmp_path, "event_camera_0", 43, mask=~m)
    src = NpzMaskSource(tmp_path)
    got = src.mask("cam0", 42, SHAPE)
    assert got is not None and got.dtype == bool
    np.testing.assert_array_equal(got, m)
    back = src.mask("event_camera_0", 43, SHAPE)
    assert back is not None
    np.testing.assert_array_equal(back, ~m)
    assert src.mask("event_camera_0", 42, SHAPE) is None
    assert src.mask("cam0", 43, SHAPE) is None
    assert src.mask("cam0", 420, SHAPE) is None
    assert (tmp_path / "cam0" / "frame_000042.npz").is_file()


def test_frame_numbers_past_six_digits_and_numpy_integers_find_their_file(tmp_path: Path) -> None:
    """Frame 1234567 reads `frame_1234567.npz`; a numpy int64 frame index reads the same file as a Python int."""
    m = _checker()
    _write(tmp_path, "cam0", 1_234_567, mask=m)
    _write(tmp_path, "cam0", 7, mask=~m)
    src = NpzMaskSource(tmp_path)
    big = src.mask("cam0", 1_234_567, SHAPE)
    assert big is not None and np.array_equal(big, m)
    seven = src.mask("cam0", np.int64(7), SHAPE)  # type: ignore[arg-type]
    assert seven is not None and np.array_equal(seven, ~m)


def test_missing_directory_is_a_config_error_and_empty_mask_dir_means_none(tmp_path: Path) -> None:
    """A mask_dir that is not a directory stops with a ConfigError naming it; "" gives NoMasks (always None)."""
    with pytest.raises(ConfigError, match="nowhere"):
        NpzMaskSource(tmp_path / "nowhere")
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(ConfigError, match="a_file"):
        mask_source(str(tmp_path / "a_file"))
    none = mask_source("")
    assert isinstance(none, NoMasks) and none.mask("cam0", 0, SHAPE) is None
    assert isinstance(mask_source(str(tmp_path)), NpzMaskSource)


def test_wrong_shape_is_a_config_error_naming_the_file(tmp_path: Path) -> None:
    """A mask at another size (transposed, or with a channel axis) is a ConfigError naming the file and the sizes."""
    bad_t = _write(tmp_path, "cam0", 1, mask=_checker((SHAPE[1], SHAPE[0])))
    bad_c = _write(tmp_path, "cam0", 2, mask=_checker()[..., None])
    src = NpzMaskSource(tmp_path)
    with pytest.raises(ConfigError) as err:
        src.mask("cam0", 1, SHAPE)
    assert str(bad_t) in str(err.value) and "(8, 6)" in str(err.value) and "(6, 8)" in str(err.value)
    with pytest.raises(ConfigError, match=r"frame_000002\.npz"):
        src.mask("cam0", 2, SHAPE)
    assert bad_c.is_file()


def test_file_without_a_mask_member_is_a_config_error_listing_its_members(tmp_path: Path) -> None:
    """An NPZ holding `seg` instead of `mask` is a ConfigError naming the file and what it holds."""
    path = _write(tmp_path, "cam0", 3, seg=_checker())
    with pytest.raises(ConfigError) as err:
        NpzMaskSource(tmp_path).mask("cam0", 3, SHAPE)
    assert str(path) in str(err.value) and "seg" in str(err.value)


def test_non_boolean_mask_is_a_config_error_naming_the_file(tmp_path: Path) -> None:
    """A float32 mask (a probability map written by mistake) is not a bool mask: ConfigError naming the file."""
    prob = np.full(SHAPE, 0.05, np.float32)
    _write(tmp_path, "cam0", 4, mask=prob)
    try:
        got = NpzMaskSource(tmp_path).mask("cam0", 4, SHAPE)
    except ConfigError as err:
        assert "frame_000004.npz" in str(err)
        return
    raise AssertionError(f"float mask accepted; {int(got.sum()) if got is not None else 0} of {prob.size} pixels "
                         "dropped from a map that was 0.05 everywhere")


@pytest.mark.parametrize("content", ["garbage", "npy"])
def test_unreadable_mask_file_is_a_pipeline_error_naming_the_file(tmp_path: Path, content: str) -> None:
    """A truncated/garbage file, or a bare .npy saved under the .npz name, stops with an OctoError naming it."""
    path = tmp_path / "cam0" / "frame_000005.npz"
    path.parent.mkdir(parents=True)
    if content == "garbage":
        path.write_bytes(b"PK\x03\x04 truncated")
    else:
        buf = io.BytesIO()
        np.save(buf, _checker())
        path.write_bytes(buf.getvalue())
    try:
        NpzMaskSource(tmp_path).mask("cam0", 5, SHAPE)
    except OctoError as err:
        assert str(path) in str(err)
        return
    except Exception as err:  # the point of the test is which exception comes out
        raise AssertionError(f"{type(err).__name__}: {err}") from err
    raise AssertionError("an unreadable file was read as a mask")


# --- voxel consistency --------------------------------------------------------------------------------------------


def test_voxel_needs_points_of_min_distinct_scans() -> None:
    """A voxel with points of 2 scans survives min_scans=2; one with 3 points of one scan does not; min_scans=3
    drops both, min_scans=1 keeps all."""
    pts = np.array([[0.01, 0.01, 0.01], [0.09, 0.05, 0.02],  # voxel (0,0,0): scans 0 and 1
                    [1.01, 0.0, 0.0], [1.02, 0.01, 0.0], [1.05, 0.05, 0.05]])  # voxel (10,0,0): scan 2 only
    tag = np.array([0, 1, 2, 2, 2])
    assert voxel_consistent(pts, tag, 0.1, 2).tolist() == [True, True, False, False, False]
    assert not voxel_consistent(pts, tag, 0.1, 3).any()
    assert voxel_consistent(pts, tag, 0.1, 1).all()


def test_voxel_edges_floor_across_zero_and_at_exact_multiples() -> None:
    """Voxels are floor(p / voxel): -0.01 and +0.01 lie in different voxels, and 0.2 belongs to [0.2, 0.3)."""
    pts = np.array([[-0.01, 0.05, 0.05], [0.01, 0.05, 0.05],
                    [0.2, 0.05, 0.05], [0.25, 0.05, 0.05], [0.19, 0.05, 0.05]])
    tag = np.array([0, 1, 2, 3, 4])
    assert voxel_consistent(pts, tag, 0.1, 2).tolist() == [False, False, True, True, False]


def test_voxel_axes_do_not_alias() -> None:
    """Points in voxels that differ in one axis only (or whose x/y/z indices are permuted) are not pooled."""
    base = np.array([[2.0, 3.0, 5.0]]) * 0.1 + 0.05
    others = np.array([[3.0, 2.0, 5.0], [2.0, 5.0, 3.0], [5.0, 3.0, 2.0], [2.0, 3.0, 6.0], [2.0, 4.0, 5.0]])
    others = others * 0.1 + 0.05
    pts = np.vstack([base, others, base - [-30.0, 12.0, 4.0]])
    tag = np.arange(pts.shape[0])
    assert not voxel_consistent(pts, tag, 0.1, 2).any()
    twice = voxel_consistent(np.vstack([pts, base]), np.append(tag, 99), 0.1, 2)
    assert twice.tolist() == [True] + [False] * 6 + [True]


def test_empty_input_and_sparse_tags() -> None:
    """No points: an empty mask. Tags need not be consecutive (window positions such as 0 and 60)."""
    assert voxel_consistent(np.zeros((0, 3)), np.zeros(0, np.int64), 0.1, 2).shape == (0,)
    pts = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [5.0, 5.0, 5.0], [5.01, 5.0, 5.0]])
    assert voxel_consistent(pts, np.array([0, 60, 60, 60]), 0.1, 2).tolist() == [True, True, False, False]


def test_large_extent_keeps_voxel_keys_apart() -> None:
    """A 400 m x 400 m x 40 m extent at 5 cm voxels (keys up to 5e10, times 61 tags) still tells neighbouring voxels
    apart: no int64 overflow or float rounding in the key."""
    rng = np.random.default_rng(1)
    far = rng.uniform([-200.0, -200.0, -20.0], [200.0, 200.0, 20.0], (2000, 3))
    pair = np.array([[123.4125, -87.6375, 3.0125], [123.4125, -87.6375, 3.0625]])  # adjacent voxels in z
    pts = np.vstack([far, pair, pair + [0.0, 0.0, 0.001]])
    tag = np.concatenate([np.arange(2000) % 61, [0, 1, 2, 3]])
    keep = voxel_consistent(pts, tag, 0.05, 2)
    assert keep[-4:].tolist() == [True, True, True, True]
    lonely = voxel_consistent(np.vstack([far, pair]), np.concatenate([np.arange(2000) % 61, [0, 1]]), 0.05, 2)
    assert lonely[-2:].tolist() == [False, False]
