"""World: procedural layout, exact ray casting against known geometry, moving vehicles at per-ray times."""

import pickle

import numpy as np
import pytest

from stages.simulate.mesh import CLASS_ID, CLASS_NAMES, MeshBuilder, car_mesh
from stages.simulate.textures import TEX_FACADE, TEX_FLAT, texture_pattern
from stages.simulate.trajectory import Trajectory
from stages.simulate.vehicles import MovingVehicle
from stages.simulate.world import World

NS = 1_000_000_000


@pytest.fixture(scope="module")
def street() -> tuple[Trajectory, World]:
    traj = Trajectory(seed=21, duration_s=15.0, t0_ns=5 * NS)
    return traj, World.build(21, traj)


def _wall_world(vehicle: MovingVehicle | None = None) -> World:
    b = MeshBuilder()
    b.quad(
        np.array([10.0, -40, -30]),
        np.array([10.0, 40, -30]),
        np.array([10.0, 40, 30]),
        np.array([10.0, -40, 30]),
        0.6,
        TEX_FLAT,
        7,
        CLASS_ID["building"],
    )
    return World(b.build(), [] if vehicle is None else [vehicle])


def test_build_is_seeded_small_and_complete(street: tuple[Trajectory, World]) -> None:
    traj, world = street
    again = World.build(21, traj)
    np.testing.assert_array_equal(world.static_mesh.vertices, again.static_mesh.vertices)
    np.testing.assert_array_equal(world.static_mesh.albedo, again.static_mesh.albedo)
    other = World.build(22, traj)
    assert other.static_mesh.n_triangles != world.static_mesh.n_triangles or not np.array_equal(
        other.static_mesh.vertices, world.static_mesh.vertices
    )
    assert 1500 < world.n_triangles < 10000
    present = set(np.unique(world.static_mesh.class_id))
    assert present == {CLASS_ID[c] for c in CLASS_NAMES if c != "moving_vehicle"}
    assert len(world.vehicles) == 2
    assert {v.object_id for v in world.vehicles}.isdisjoint(set(np.unique(world.static_mesh.object_id)))


def test_cast_against_a_known_wall_is_exact() -> None:
    world = _wall_world()
    rng = np.random.default_rng(0)
    dirs = np.c_[np.ones(500), rng.uniform(-1, 1, (500, 2))] * rng.uniform(0.5, 3.0, (500, 1))  # not unit
    origin = np.array([1.0, 0.5, 2.0])
    hits = world.cast(origin, dirs, 0)
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    expect = (10.0 - origin[0]) / unit[:, 0]
    np.testing.assert_allclose(hits.range_m, expect, atol=1e-4)
    np.testing.assert_allclose(hits.point_world[:, 0], 10.0, atol=1e-4)
    np.testing.assert_allclose(hits.normal_world, np.tile([-1.0, 0, 0], (500, 1)), atol=1e-6)
    np.testing.assert_allclose(hits.albedo, 0.6, atol=1e-6)
    assert (hits.object_id == 7).all() and (hits.class_id == CLASS_ID["building"]).all()
    assert not hits.is_dynamic.any()
    miss = world.cast(origin, np.array([[-1.0, 0.0, 0.0]]), 0)
    assert np.isinf(miss.range_m[0]) and np.isnan(miss.point_world[0]).all() and miss.object_id[0] == -1


def test_moving_vehicle_is_hit_at_each_rays_own_time() -> None:
    # A car drives along +y at 5 m/s past x=5, in front of the wall at x=10; rays look along +x.
    body = car_mesh(4.0, 1.8, 0.7, obj=100, cls=CLASS_ID["moving_vehicle"]).build()
    car = MovingVehicle(100, body, np.array([[5.0, -50.0], [5.0, 50.0]]), 5.0, t_ref_ns=2 * NS, s_ref_m=50.0)
    world = _wall_world(car)
    n = 400
    t = np.arange(n, dtype=np.int64) * (4 * NS // n)  # 0 .. 4 s, one ray per time step
    dirs = np.tile([1.0, 0.0, 0.0], (n, 1))
    origins = np.tile([0.0, 0.0, 0.8], (n, 1))
    hits = world.cast(origins, dirs, t)
    car_y = 5.0 * (t / NS - 2.0)  # car centre y at each ray's time
    covers = np.abs(car_y) < 2.0  # the ray at y=0 is within the car's 4 m length
    clear = np.abs(np.abs(car_y) - 2.0) > 1e-3  # skip rays grazing the car's front/back edge
    np.testing.assert_array_equal(hits.is_dynamic[clear], covers[clear])
    covers &= clear
    assert (hits.object_id[covers] == 100).all()
    assert (hits.class_id[covers] == CLASS_ID["moving_vehicle"]).all()
    side_x = 5.0 - 0.9  # the car's right side faces the ray
    np.testing.assert_allclose(hits.range_m[covers], side_x, atol=1e-4)
    np.testing.assert_allclose(hits.normal_world[covers], np.tile([-1.0, 0, 0], (covers.sum(), 1)), atol=1e-5)
    np.testing.assert_allclose(hits.range_m[~covers & clear], 10.0, atol=1e-4)
    # Scalar time: the same answer as per-ray times equal to it.
    one = world.cast(origins[:5], dirs[:5], 2 * NS)
    assert one.is_dynamic.all()
    poses = world.dynamic_object_poses(np.array([2 * NS, 3 * NS]))[100]
    np.testing.assert_allclose(poses[:, :3, 3], [[5.0, 0.0, 0.0], [5.0, 5.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(car.velocity_world_mps(np.array([2 * NS]))[0], [0.0, 5.0, 0.0], atol=1e-12)


def test_textures_give_structure_and_albedo_stays_in_range(street: tuple[Trajectory, World]) -> None:
    u, v = np.meshgrid(np.linspace(0, 30, 300), np.linspace(0, 15, 150))
    facade = texture_pattern(np.full(u.size, TEX_FACADE, np.int8), u.ravel(), v.ravel()).reshape(u.shape)
    assert facade.std() > 0.1 and facade.min() < 0.5 < facade.max()
    traj, world = street
    pose = traj.world_T_body(np.array([traj.t0_ns + 6 * NS]))[0]
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(20000, 3))
    hits = world.cast(pose[:3, 3] + [0, 0, 1.8], dirs, traj.t0_ns + 6 * NS)
    a = hits.albedo[hits.hit]
    assert a.min() >= 0.0 and a.max() <= 1.0 and a.std() > 0.1


def test_geometry_constrains_all_six_dof_along_the_drive(street: tuple[Trajectory, World]) -> None:
    """Surface normals seen from the roof span 3-D and the point-to-plane Hessian is well conditioned."""
    traj, world = street
    rng = np.random.default_rng(2)
    az = rng.uniform(-np.pi, np.pi, 30000)
    el = np.deg2rad(rng.uniform(-22.5, 22.5, 30000))
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    for t_s in (1.0, 6.0, 9.0, 14.0):
        t = traj.t0_ns + int(t_s * NS)
        pose = traj.world_T_body(np.array([t]))[0]
        hits = world.cast(pose[:3, 3] + [0, 0, 1.85], dirs, t)
        ok = hits.hit & (hits.range_m < 100)
        n, p = hits.normal_world[ok].astype(np.float64), hits.point_world[ok] - pose[:3, 3]
        jac = np.c_[np.cross(p, n) / 10.0, n]  # point-to-plane Jacobian rows, rotation scaled by 10 m
        eig = np.linalg.eigvalsh(jac.T @ jac / len(jac))
        trans_eig = np.linalg.eigvalsh(n.T @ n / len(n))
        assert trans_eig.min() > 0.06, f"t={t_s}s: a translation is weakly constrained ({trans_eig})"
        assert eig.max() / eig.min() < 40.0, f"t={t_s}s: ill-conditioned point-to-plane problem ({eig})"


def test_crossing_vehicle_passes_in_front_of_the_ego(street: tuple[Trajectory, World]) -> None:
    traj, world = street
    crossing = world.vehicles[0]
    t = traj.sample_times_ns(20.0)
    ego = traj.world_T_body(t)
    car = crossing.world_T_vehicle(t)[:, :3, 3]
    rel = np.einsum("nji,nj->ni", ego[:, :3, :3], car - ego[:, :3, 3])  # car in the ego body frame
    ahead = (rel[:, 0] > 8.0) & (rel[:, 0] < 40.0)
    assert ahead.any()
    lateral = rel[ahead, 1]
    assert lateral.min() < -3.0 and lateral.max() > 3.0, "it crosses from one side of the view to the other"


def test_world_pickles_for_dask_workers(street: tuple[Trajectory, World]) -> None:
    traj, world = street
    dirs = np.random.default_rng(3).normal(size=(1000, 3))
    before = world.cast(np.array([0.0, 0.0, 1.5]), dirs, traj.t0_ns)
    clone = pickle.loads(pickle.dumps(world))
    after = clone.cast(np.array([0.0, 0.0, 1.5]), dirs, traj.t0_ns)
    np.testing.assert_array_equal(before.range_m, after.range_m)
    np.testing.assert_array_equal(before.albedo, after.albedo)


def test_cast_rejects_mismatched_origins() -> None:
    with pytest.raises(ValueError, match="origins_world"):
        _wall_world().cast(np.zeros((3, 3)), np.ones((5, 3)), 0)
