"""Free-space carving (`stages.ground_truth.free_space`): the beam grid of real and simulated Ouster metadata, the
destaggered min filter, and the votes on hand-made scenes (a ring of wall around the sensor, ray-cast exactly)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ouster.sdk import core

from stages.ground_truth.free_space import BeamGrid, free_votes, min_filtered_range
from stages.odometry.api import ScanGeometry
from stages.simulate.lidar import ouster_metadata_json

OS2_JSON = "ouster_os2_128_single/OS-2-128-U1_v2.3.0_1024x10.json"
WALL_RADIUS_M = 20.0


def _geometry(text: str) -> tuple[core.SensorInfo, ScanGeometry, BeamGrid]:
    """Sensor info, lookup table and beam grid of a metadata JSON, built as the stage's open_job builds them."""
    info = core.SensorInfo(text)
    geo = ScanGeometry.from_sensor_info(info)
    return info, geo, BeamGrid.from_directions(geo.direction, geo.pixel_shift_by_row)


@pytest.fixture(scope="module")
def sim() -> tuple[core.SensorInfo, ScanGeometry, BeamGrid]:
    """The simulator's OS1-64 1024x10 (the mini sequence's LiDAR)."""
    return _geometry(ouster_metadata_json(64, 1024, 10))


@pytest.fixture(scope="module")
def os2(fixtures_dir: Path) -> tuple[core.SensorInfo, ScanGeometry, BeamGrid]:
    """The real OS2-128 1024x10 of the shared fixture (fw 2.3 metadata)."""
    return _geometry((fixtures_dir / OS2_JSON).read_text())


def _all_pixels(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = np.divmod(np.arange(shape[0] * shape[1]), shape[1])
    return rows, cols


def _destaggered_col(grid: BeamGrid, row: np.ndarray, col: np.ndarray, width: int) -> np.ndarray:
    return (col + grid.pixel_shift_by_row[row]) % width


# --- (a) the beam grid ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["os2", "sim"])
def test_every_beam_direction_maps_back_to_its_own_pixel(which: str, request: pytest.FixtureRequest) -> None:
    """Each pixel's LUT direction (any length) looks up its own (row, column), on real and simulated metadata."""
    _, geo, grid = request.getfixturevalue(which)
    h, w = geo.shape
    rows, cols = _all_pixels((h, w))
    for scale in (1.0, 37.5):
        row, col = grid.lookup(geo.direction.reshape(-1, 3) * scale)
        np.testing.assert_array_equal(row, rows)
        np.testing.assert_array_equal(col, cols)
    assert abs(abs(grid.daz_rad) * w - 2 * np.pi) < 1e-9
    np.testing.assert_array_equal(grid.pixel_shift_by_row, geo.pixel_shift_by_row)


@pytest.mark.parametrize("which", ["os2", "sim"])
def test_azimuth_steps_move_one_column_and_wrap(which: str, request: pytest.FixtureRequest) -> None:
    """Turning a beam by k column steps lands k columns on (mod W, through the seam); 0.4 of a step stays home."""
    _, geo, grid = request.getfixturevalue(which)
    h, w = geo.shape
    d = geo.direction.reshape(-1, 3)
    rows, cols = _all_pixels((h, w))
    for k, expected_shift in ((0.4, 0), (-0.4, 0), (1.0, 1), (-1.0, -1), (3.0, 3)):
        a = k * grid.daz_rad
        rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        row, col = grid.lookup(d @ rz.T)
        np.testing.assert_array_equal(row, rows)
        np.testing.assert_array_equal(col, (cols + expected_shift) % w)


@pytest.mark.parametrize("which", ["os2", "sim"])
def test_destaggered_columns_share_one_azimuth(which: str, request: pytest.FixtureRequest) -> None:
    """The stage's destagger convention (roll row h by +shift[h]) is the SDK's, and it lines the beams up: after
    destaggering, every row of a column looks the same way (within half a column)."""
    info, geo, grid = request.getfixturevalue(which)
    h, w = geo.shape
    az = np.arctan2(geo.direction[..., 1], geo.direction[..., 0])
    rows, cols = _all_pixels((h, w))
    mine = np.empty((h, w))
    mine[rows, _destaggered_col(grid, rows, cols, w)] = az.ravel()
    np.testing.assert_array_equal(mine, core.destagger(info, az))
    spread = np.angle(np.exp(1j * (mine - mine[:1])))
    assert np.abs(spread).max() < 0.5 * abs(grid.daz_rad)


def test_elevation_beyond_half_a_row_spacing_is_outside_the_beams(sim: tuple) -> None:
    """Just above the top beam (within half a mean spacing) is the top row; farther is -1 (no beam)."""
    grid = sim[2]
    el = grid.row_elevation_rad
    half = (el.max() - el.min()) / (el.size - 1) * 0.5
    top, bottom = int(np.argmax(el)), int(np.argmin(el))
    probe = np.array([el.max() + 0.8 * half, el.max() + 1.2 * half, el.min() - 0.8 * half, el.min() - 1.2 * half])
    az = grid.az0_rad[top]
    d = np.column_stack([np.cos(probe) * np.cos(az), np.cos(probe) * np.sin(az), np.sin(probe)])
    row, col = grid.lookup(d)
    assert row.tolist() == [top, -1, bottom, -1]
    assert col[0] == 0 and col[1] == -1


@pytest.mark.parametrize(("which", "range_m"), [("os2", 100.0), ("sim", 20.0)])
def test_far_returns_map_back_to_their_own_pixel(which: str, range_m: float, request: pytest.FixtureRequest) -> None:
    """Points of the LUT (beam origins offset from the sensor origin) at long range still map home."""
    _, geo, grid = request.getfixturevalue(which)
    h, w = geo.shape
    row, col = grid.lookup(geo.xyz(np.full((h, w), int(range_m * 1000))).reshape(-1, 3))
    rows, cols = _all_pixels((h, w))
    np.testing.assert_array_equal(row, rows)
    np.testing.assert_array_equal(col, cols)


# --- the min filter -------------------------------------------------------------------------------------------


def test_min_filter_is_the_3x3_minimum_of_the_sdk_destaggered_image(sim: tuple) -> None:
    """Against a brute-force 3x3 minimum on `core.destagger`'s image (columns wrap, rows clamp), inf and 0 kept."""
    info, geo, grid = sim
    h, w = geo.shape
    rng = np.random.default_rng(3)
    r = rng.uniform(1.0, 80.0, (h, w))
    r[rng.random((h, w)) < 0.1] = np.inf
    r[:, 500:503] = 0.0
    d = core.destagger(info, r)
    padded = np.vstack([d[:1], d, d[-1:]])
    padded = np.hstack([padded[:, -1:], padded, padded[:, :1]])
    ref = np.min([padded[1 + dr:1 + dr + h, 1 + dc:1 + dc + w] for dr in (-1, 0, 1) for dc in (-1, 0, 1)], axis=0)
    got = min_filtered_range(r, grid.pixel_shift_by_row)
    np.testing.assert_array_equal(core.destagger(info, got), ref)
    all_inf = np.full((h, w), np.inf)
    assert np.isinf(min_filtered_range(all_inf, grid.pixel_shift_by_row)).all()


# --- (b) votes on hand-made scenes ----------------------------------------------------------------------------


def _rot_z(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _poses(w: int, start: tuple[float, float, float], travel: tuple[float, float, float],
           yaw0: float, yaw_travel: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-column LiDAR origin (W,3) and world -> LiDAR rotation (W,3,3) of a sensor moving linearly through the
    sweep (column order = time order)."""
    f = np.arange(w) / (w - 1)
    origin = np.asarray(start)[None, :] + f[:, None] * np.asarray(travel)[None, :]
    lidar_R_world = np.stack([_rot_z(yaw0 + fi * yaw_travel).T for fi in f])
    return np.ascontiguousarray(origin), np.ascontiguousarray(lidar_R_world)


def _ring_scan(direction: np.ndarray, origin: np.ndarray, lidar_R_world: np.ndarray,
               radius: float = WALL_RADIUS_M) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast an ideal sensor (beams from the column's origin, unit `direction` (H,W,3)) onto a vertical wall
    ring of `radius` about the world z axis: measured ranges (H,W) and world points (H,W,3)."""
    world_dir = np.einsum("wji,hwj->hwi", lidar_R_world, direction)  # lidar_R_world.T @ d, per column
    o = np.broadcast_to(origin[None, :, :], world_dir.shape)
    a = world_dir[..., 0] ** 2 + world_dir[..., 1] ** 2
    b = 2 * (o[..., 0] * world_dir[..., 0] + o[..., 1] * world_dir[..., 1])
    c = o[..., 0] ** 2 + o[..., 1] ** 2 - radius**2
    t = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
    return t, o + t[..., None] * world_dir


def _votes(points: np.ndarray, origin: np.ndarray, lidar_R_world: np.ndarray, range_min: np.ndarray,
           grid: BeamGrid, margin_m: float = 0.3, margin_rel: float = 0.02,
           votes: np.ndarray | None = None) -> np.ndarray:
    """free_votes with the dtypes the stage passes (float32 points and ranges, float64 poses)."""
    out = np.zeros(points.shape[0], np.int32) if votes is None else votes
    free_votes(np.ascontiguousarray(points, np.float32), origin, lidar_R_world,
               np.ascontiguousarray(range_min, np.float32), grid.row_elevation_rad, grid.az0_rad, grid.daz_rad,
               grid.offset_m, margin_m, margin_rel, out)
    return out


@pytest.fixture(scope="module")
def ideal(sim: tuple) -> tuple[np.ndarray, BeamGrid]:
    """Unit beam directions (H,W,3) of the simulated sensor taken as beams from the sensor origin, and its grid."""
    _, geo, grid = sim
    return geo.direction, grid


def test_static_wall_seen_from_two_moving_poses_gets_no_votes(ideal: tuple) -> None:
    """Every wall point of scan A is hit where it is by scan B (moving 1 m and turning 5 deg during its sweep, as
    at 36 km/h): no votes even with tight margins, and the same the other way round. Not vacuous: taking B's
    middle-column pose for all its columns (ignoring the motion within the sweep) does vote."""
    direction, grid = ideal
    h, w = direction.shape[:2]
    oa, ra = _poses(w, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    ob, rb = _poses(w, (4.0, 1.0, 0.2), (1.0, 0.3, 0.0), 0.5, np.deg2rad(5.0))
    range_a, pts_a = _ring_scan(direction, oa, ra)
    range_b, pts_b = _ring_scan(direction, ob, rb)
    min_a = min_filtered_range(range_a, grid.pixel_shift_by_row)
    min_b = min_filtered_range(range_b, grid.pixel_shift_by_row)
    votes_ab = _votes(pts_a.reshape(-1, 3), ob, rb, min_b, grid, 0.1, 0.0)
    votes_ba = _votes(pts_b.reshape(-1, 3), oa, ra, min_a, grid, 0.1, 0.0)
    # leave out the wedge at B's sweep seam (first/last column, behind the sensor): B turned 5 deg between them,
    # so no column of B measured the wall there
    q = (pts_a.reshape(-1, 3) - ob[w // 2]) @ rb[w // 2].T
    off_seam = np.abs(np.arctan2(q[:, 1], q[:, 0])) < np.deg2rad(170.0)
    assert off_seam.sum() > 0.9 * h * w
    assert votes_ab[off_seam].max() == 0
    assert votes_ba.max() == 0
    mid_o, mid_r = np.repeat(ob[w // 2:w // 2 + 1], w, axis=0), np.repeat(rb[w // 2:w // 2 + 1], w, axis=0)
    assert _votes(pts_a.reshape(-1, 3), mid_o, mid_r, min_b, grid, 0.1, 0.0).mean() > 0.03


def test_point_in_space_a_later_scan_sees_through_gets_a_vote_from_each(ideal: tuple) -> None:
    """A car's point at 8 m (in front of the 20 m wall) gets one vote from each later scan whose beams pass through
    it (votes accumulate), while a point behind the wall and the wall itself get none."""
    direction, grid = ideal
    w = direction.shape[1]
    voters = [_poses(w, (x, 0.0, 0.0), (1.0, 0.0, 0.0), 0.0, np.deg2rad(2.0)) for x in (1.0, 2.0)]
    car = np.array([8.0, 0.5, -0.3])
    behind = np.array([30.0, 0.5, -0.3])
    wall = np.array([WALL_RADIUS_M - 0.05, 0.0, 0.0])
    query = np.stack([car, behind, wall, car])
    votes = np.zeros(4, np.int32)
    votes[3] = 5
    for origin, rot in voters:
        rng, _ = _ring_scan(direction, origin, rot)
        _votes(query, origin, rot, min_filtered_range(rng, grid.pixel_shift_by_row), grid, votes=votes)
    assert votes.tolist() == [2, 0, 0, 7]


def test_point_occluded_by_an_object_gets_no_vote(ideal: tuple) -> None:
    """A wall point hidden from scan A behind a car at 8 m is not voted free by A (A's beam stops at the car);
    the car's own points are not voted free by A (hit where they are), but are by a car-less scan from there."""
    direction, grid = ideal
    w = direction.shape[1]
    oa, ra = _poses(w, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    range_a, _ = _ring_scan(direction, oa, ra)
    # a car box in front of A: azimuth within +-10 deg, elevation below 0, at x = 8 m
    az = np.arctan2(direction[..., 1], direction[..., 0])
    el = np.arctan2(direction[..., 2], np.hypot(direction[..., 0], direction[..., 1]))
    car_px = (np.abs(az) < np.deg2rad(10.0)) & (el < 0.0)
    range_car = np.where(car_px, 8.0 / np.cos(az) / np.cos(el), range_a)
    car_points = (direction * range_car[..., None])[car_px]
    wall_behind_car = (direction * range_a[..., None])[car_px]
    min_car = min_filtered_range(range_car, grid.pixel_shift_by_row)
    min_empty = min_filtered_range(range_a, grid.pixel_shift_by_row)
    assert _votes(wall_behind_car, oa, ra, min_car, grid).max() == 0
    assert _votes(car_points, oa, ra, min_car, grid).max() == 0
    assert _votes(car_points, oa, ra, min_empty, grid).min() == 1
    assert car_px.sum() > 100


def test_margin_absolute_plus_relative_decides_the_vote(ideal: tuple) -> None:
    """Along one beam: free when the measured range exceeds r + margin_m + margin_rel * r, not when it falls short
    by 1 cm."""
    direction, grid = ideal
    w = direction.shape[1]
    origin, rot = _poses(w, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    rng, _ = _ring_scan(direction, origin, rot)
    range_min = min_filtered_range(rng, grid.pixel_shift_by_row).astype(np.float32)
    row, col = 20, 300
    measured = float(range_min[row, col])
    margin_m, margin_rel = 0.5, 0.05
    r_edge = (measured - margin_m) / (1 + margin_rel)
    d = direction[row, col]
    query = np.stack([d * (r_edge - 0.01), d * (r_edge + 0.01)])
    assert _votes(query, origin, rot, range_min, grid, margin_m, margin_rel).tolist() == [1, 0]
    assert _votes(query, origin, rot, range_min, grid, 0.0, 0.0).tolist() == [1, 1]


def test_no_return_counts_as_seen_through_but_an_unmapped_column_never_votes(ideal: tuple) -> None:
    """Pixels without a return (inf: the beam went to the sky) vote for points along them; columns without a main
    time (range 0) vote for nothing, however far they might have seen."""
    direction, grid = ideal
    w = direction.shape[1]
    origin, rot = _poses(w, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    rng, _ = _ring_scan(direction, origin, rot)
    sky, unmapped = rng.copy(), rng.copy()
    sky[:, 270:331] = np.inf  # wide enough that the destaggered 3x3 neighbourhood stays inside it
    unmapped[:, 270:331] = 0.0
    query = np.stack([direction[32, 300] * 50.0, direction[32, 300] * 5.0])  # beyond the wall, in front of it
    assert _votes(query, origin, rot, min_filtered_range(rng, grid.pixel_shift_by_row), grid).tolist() == [0, 1]
    assert _votes(query, origin, rot, min_filtered_range(sky, grid.pixel_shift_by_row), grid).tolist() == [1, 1]
    assert _votes(query, origin, rot, min_filtered_range(unmapped, grid.pixel_shift_by_row), grid).tolist() == [0, 0]


def test_min_filter_neighbour_in_the_destaggered_row_above_blocks_the_vote(ideal: tuple) -> None:
    """One near return (a small object at 5 m) shields the pixels around it in the destaggered image: a point at
    10 m along the beam just below it is not voted free, one 3 destaggered columns aside is."""
    direction, grid = ideal
    w = direction.shape[1]
    origin, rot = _poses(w, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    rng, _ = _ring_scan(direction, origin, rot)
    shift = grid.pixel_shift_by_row
    row, dcol = 30, 400
    rng[row, (dcol - shift[row]) % w] = 5.0
    range_min = min_filtered_range(rng, shift)
    below = direction[row + 1, (dcol - shift[row + 1]) % w]
    aside = direction[row + 1, (dcol + 3 - shift[row + 1]) % w]
    assert shift[row] != shift[row + 1]  # the staggered neighbour is not the destaggered one
    query = np.stack([below * 10.0, aside * 10.0])
    assert _votes(query, origin, rot, range_min, grid).tolist() == [0, 1]


def test_static_edge_of_a_near_wall_is_not_voted_free_by_its_own_scan(os2: tuple) -> None:
    """A scan votes on its own points (same pose): a wall at 10 m whose top edge is at sensor height, the far
    wall at 40 m above it. None of the near wall's points may be voted free by the very scan that hit them: the
    lookup must start each beam at its own origin (the LUT offset, 78 mm above the sensor origin on the OS2);
    from the sensor origin, the points within ~15 m map 2-3 rows above their own beam."""
    _, geo, _ = os2
    grid = BeamGrid.from_directions(geo.direction, geo.pixel_shift_by_row, geo.offset_m)
    d, o = geo.direction, geo.offset_m
    w = d.shape[1]
    forward = d[..., 0] > 1e-3
    t_near = np.where(forward, (10.0 - o[..., 0]) / np.where(forward, d[..., 0], 1.0), np.nan)
    t_far = np.where(forward, (40.0 - o[..., 0]) / np.where(forward, d[..., 0], 1.0), np.inf)
    xyz_near = o + t_near[..., None] * d
    on_near = forward & (xyz_near[..., 2] < 0.0) & (np.abs(xyz_near[..., 1]) < 5.0)
    xyz = o + np.where(on_near, t_near, t_far)[..., None] * d
    rng = np.where(forward, np.where(on_near, t_near, t_far), np.inf)  # as world_scan: from the beam origin
    origin, rot = _poses(w, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    votes = _votes(xyz[on_near], origin, rot, min_filtered_range(rng, geo.pixel_shift_by_row), grid)
    assert on_near.sum() > 1000
    assert votes.sum() == 0
    from_sensor_origin = BeamGrid.from_directions(geo.direction, geo.pixel_shift_by_row)
    rng_sensor = np.where(forward, np.linalg.norm(xyz, axis=-1), np.inf)
    assert _votes(xyz[on_near], origin, rot, min_filtered_range(rng_sensor, geo.pixel_shift_by_row),
                  from_sensor_origin).sum() > 100  # not vacuous: the lookup without the offset fails here
