"""Points from decoded ranges: the sensor's XYZLut, zero returns, range crop, per-point times in both layouts."""

from __future__ import annotations

import numpy as np
import pytest

from stages.odometry.points import ScanGeometry, pixel_column, scan_points


@pytest.fixture(scope="module")
def info():  # type: ignore[no-untyped-def]
    from ouster.sdk import core

    from stages.simulate.lidar import ouster_metadata_json

    return core.SensorInfo(ouster_metadata_json(64, 1024, 10))


def _scan(shape: tuple[int, int], seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = rng.integers(500, 120_000, shape).astype(np.uint32)
    r[rng.random(shape) < 0.2] = 0
    return r


def test_xyz_is_ouster_xyzlut(info) -> None:  # type: ignore[no-untyped-def]
    from ouster.sdk import core

    geo = ScanGeometry.from_sensor_info(info)
    r = _scan(geo.shape)
    ref = np.asarray(core.XYZLut(info, use_extrinsics=False)(r))
    ok = r > 0
    assert np.abs(geo.xyz(r)[ok] - ref[ok]).max() < 1e-9


def test_drops_zero_returns_untimed_columns_and_crops_range(info) -> None:  # type: ignore[no-untyped-def]
    geo = ScanGeometry.from_sensor_info(info)
    h, w = geo.shape
    r = _scan((h, w))
    t = np.arange(w, dtype=np.int64) * 97_656 + 1_000_000_000
    t[100:116] = -1  # a missing packet
    pts = scan_points(7, r, t, geo, min_range_m=1.0, max_range_m=100.0)
    flat = r.reshape(-1).astype(np.float64) * 1e-3
    col = np.tile(np.arange(w), h)
    expect = (flat > 0) & (t[col] >= 0) & (flat >= 1.0) & (flat <= 100.0)
    assert np.array_equal(pts.pixel, np.flatnonzero(expect))
    assert pts.counts["zero_return"] == int((r == 0).sum())
    assert pts.counts["no_time"] == int(((r > 0).reshape(h, w)[:, 100:116]).sum())
    assert sum(pts.counts.values()) + pts.pixel.size == h * w
    assert np.allclose(np.linalg.norm(pts.xyz - geo.offset_m.reshape(-1, 3)[pts.pixel], axis=1),
                       flat[pts.pixel] * np.linalg.norm(geo.direction.reshape(-1, 3)[pts.pixel], axis=1))
    assert np.array_equal(pts.t_ns, t[col[pts.pixel]])
    assert pts.t_ref_ns == int(t[col[pts.pixel]].max())


def test_destaggered_images_give_the_same_points(info) -> None:  # type: ignore[no-untyped-def]
    from ouster.sdk import core

    geo = ScanGeometry.from_sensor_info(info)
    h, w = geo.shape
    t = np.arange(w, dtype=np.int64) * 97_656
    col = np.broadcast_to(np.arange(w), (h, w)).copy()
    assert np.array_equal(pixel_column((h, w), geo.pixel_shift_by_row, "destaggered"), core.destagger(info, col))
    r = _scan((h, w), 1)
    a = scan_points(0, r, t, geo, 1.0, 100.0, "staggered")
    b = scan_points(0, core.destagger(info, r), t, geo, 1.0, 100.0, "destaggered")
    assert np.array_equal(a.pixel, b.pixel) and np.allclose(a.xyz, b.xyz) and np.array_equal(a.t_ns, b.t_ns)


def test_pre_lock_columns_with_negative_times_are_kept_when_mapped(info) -> None:  # type: ignore[no-untyped-def]
    """clock_sync maps scans recorded before the Ouster's sync lock to negative main times: `mapped` decides."""
    geo = ScanGeometry.from_sensor_info(info)
    h, w = geo.shape
    r = _scan((h, w), 2)
    t = np.arange(w, dtype=np.int64) * 97_656 - 2_500_000_000
    mapped = np.ones(w, bool)
    mapped[:16] = False
    pts = scan_points(3, r, t, geo, 1.0, 100.0, column_mapped=mapped)
    assert pts.t_ns.min() >= t[16] and pts.t_ref_ns < 0
    assert pts.counts["no_time"] == int((r[:, :16] > 0).sum())
    legacy = scan_points(3, r, t, geo, 1.0, 100.0)  # without a mask, negative times mean "no time"
    assert legacy.pixel.size == 0
