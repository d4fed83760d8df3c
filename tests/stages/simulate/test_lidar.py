"""Ouster model: metadata parses with its profile, packets decode with ouster-sdk to the true geometry (exact
model) or to the reported noisy ranges (the OS1 noise model, whose statistics are checked here)."""

import json

import numpy as np
import pytest
from ouster.sdk import core

from stages.simulate.lidar import (
    RETURN_DROPOUT,
    RETURN_GRAZING,
    RETURN_NO_SURFACE,
    RETURN_OK,
    RETURN_OUT_OF_RANGE,
    RNG19_MAX_MM,
    LidarRays,
    column_times_ns,
    measure_ranges,
    ouster_metadata_json,
    render_scan,
    scan_packets,
)
from stages.simulate.presets import EXACT_LIDAR, OS1_NOISE
from stages.simulate.rig_geometry import BODY_T_LIDAR
from stages.simulate.trajectory import Trajectory
from stages.simulate.world import World

NS = 1_000_000_000
T0 = 1_700_000_000_000_000_000
DEV_OFFSET_NS = -1_699_999_000_000_000_000  # device clock: time since sensor boot (+ a skew, below)


@pytest.fixture(scope="module")
def info() -> core.SensorInfo:
    return core.SensorInfo(ouster_metadata_json(serial="122233000777", init_id=4242))


@pytest.fixture(scope="module")
def scan(info: core.SensorInfo) -> dict:
    traj = Trajectory(seed=5, duration_s=15.0, t0_ns=T0)
    world = World.build(5, traj)
    t_col = column_times_ns(T0 + 6 * NS, info)  # mid-drive, ~10 m/s: a real rolling sweep
    t_dev = T0 + DEV_OFFSET_NS + ((t_col - T0) * 1.00002).astype(np.int64)
    frame, truth = render_scan(
        world,
        info,
        BODY_T_LIDAR,
        traj,
        t_col,
        t_dev,
        77,
        np.random.default_rng(0),
        rays=LidarRays.from_info(info),
    )
    return {"traj": traj, "world": world, "frame": frame, "truth": truth, "t_dev": t_dev, "t_col": t_col}


def _decode(info: core.SensorInfo, packets: list[bytes]) -> tuple[core.LidarFrame, list[bool], int]:
    pf = core.PacketFormat(info)
    batcher = core.FrameBatcher(info)
    frame = core.LidarFrame(info)
    done = []
    for i, buf in enumerate(packets):
        pkt = core.LidarPacket(pf)
        np.asarray(pkt.buf)[:] = np.frombuffer(buf, np.uint8)
        pkt.host_timestamp = 1 + i  # the batcher only finalises frames of packets with host times
        done.append(batcher.batch(pkt, frame))
    return frame, done, batcher.dropped_packets()


def test_metadata_is_real_format_and_keeps_the_profile(info: core.SensorInfo) -> None:
    text = ouster_metadata_json(serial="122233000777", init_id=4242)
    meta = json.loads(text)
    assert meta["lidar_data_format"]["udp_profile_lidar"] == "RNG19_RFL8_SIG16_NIR16"
    assert str(info.format.udp_profile_lidar) == "RNG19_RFL8_SIG16_NIR16"
    assert str(info.config.timestamp_mode) == "TIME_FROM_SYNC_PULSE_IN"
    assert str(info.config.lidar_mode) == "1024x10" and info.format.fps == 10
    assert (info.format.pixels_per_column, info.format.columns_per_frame) == (64, 1024)
    assert info.init_id == 4242 and info.sn == 122233000777 and info.prod_line == "OS-1-64"
    alt, az = np.array(info.beam_altitude_angles), np.array(info.beam_azimuth_angles)
    assert alt[0] == pytest.approx(22.5, abs=0.05) and alt[-1] == pytest.approx(-22.5, abs=0.05)
    assert np.all(np.diff(alt) < 0) and np.abs(az).max() == pytest.approx(3.164)
    assert info.beam_to_lidar_transform[0, 3] == pytest.approx(info.lidar_origin_to_beam_origin_mm)
    assert core.PacketFormat(info).lidar_packet_size == 12544
    # the JSON round-trips through the SDK with the profile intact
    assert str(core.SensorInfo(info.to_json_string()).format.udp_profile_lidar) == "RNG19_RFL8_SIG16_NIR16"
    other = core.SensorInfo(ouster_metadata_json(cols=2048))
    assert other.format.columns_per_frame == 2048 and str(other.config.lidar_mode) == "2048x10"
    with pytest.raises(ValueError, match="lidar mode"):
        ouster_metadata_json(cols=1000)


def test_packets_decode_to_the_true_ranges_times_and_points(info: core.SensorInfo, scan: dict) -> None:
    packets = scan_packets(info, scan["frame"])
    assert len(packets) == 64 and all(len(p) == 12544 for p in packets)
    decoded, done, dropped = _decode(info, packets)
    assert done == [False] * 63 + [True], "the frame completes exactly on its last packet"
    assert dropped == 0
    assert decoded.complete() and decoded.frame_id == 77
    np.testing.assert_array_equal(decoded.timestamp.astype(np.int64), scan["t_dev"])
    np.testing.assert_array_equal(decoded.measurement_id, np.arange(1024))
    assert (decoded.status & 1).all()
    rng_mm = decoded.field(core.ChanField.RANGE).astype(np.int64)
    truth = scan["truth"]
    ret = rng_mm > 0
    assert 0.6 < ret.mean() < 0.98
    np.testing.assert_array_less(np.abs(rng_mm[ret] / 1000.0 - truth.range_m[ret]), 0.0005 + 1e-6)
    missing = truth.range_m[~ret]
    assert np.all(~np.isfinite(missing) | (missing > 100.0) | (missing < 0.5)), "no return only out of range"
    for name in (core.ChanField.REFLECTIVITY, core.ChanField.SIGNAL, core.ChanField.NEAR_IR):
        np.testing.assert_array_equal(decoded.field(name), scan["frame"].field(name))
    refl = decoded.field(core.ChanField.REFLECTIVITY)[ret]
    assert refl.min() >= 1 and (refl > 100).any(), "lane markings are retro-reflective"
    # XYZLut points moved with each column's pose land on the true hit points (proves the geometry)
    xyz = core.XYZLut(info, use_extrinsics=False)(decoded)
    pose = truth.world_T_lidar
    world_pts = np.einsum("wij,hwj->hwi", pose[:, :3, :3], xyz) + pose[None, :, :3, 3]
    err = np.linalg.norm(world_pts[ret] - truth.point_world[ret], axis=1)
    assert err.max() < 0.02 and np.median(err) < 0.001


def test_sweep_is_rendered_per_column_time(info: core.SensorInfo, scan: dict) -> None:
    """Using a single pose for the whole sweep misplaces points by ~1 m at 10 m/s: deskew matters."""
    truth, traj = scan["truth"], scan["traj"]
    np.testing.assert_array_equal(truth.column_t_ns, scan["t_col"])
    assert truth.column_t_ns[-1] - truth.column_t_ns[0] == pytest.approx(0.1 * NS, rel=0.01)
    np.testing.assert_allclose(truth.world_T_lidar, traj.world_T_body(scan["t_col"]) @ BODY_T_LIDAR)
    rays = LidarRays.from_info(info)
    ret = np.isfinite(truth.range_m)
    p_sensor = rays.offset_m + truth.range_m[..., None] * rays.unit_dir
    first = truth.world_T_lidar[0]
    skewed = np.einsum("ij,hwj->hwi", first[:3, :3], p_sensor) + first[:3, 3]
    shift = np.linalg.norm(skewed[ret] - truth.point_world[ret], axis=1)
    assert shift.max() > 0.7
    cols = np.broadcast_to(np.arange(1024), ret.shape)[ret]
    assert shift[cols < 10].max() < 0.05


@pytest.fixture(scope="module")
def noisy(info: core.SensorInfo, scan: dict) -> tuple[core.LidarFrame, object]:
    """The same sweep read by the OS1 noise model of the presets."""
    return render_scan(scan["world"], info, BODY_T_LIDAR, scan["traj"], scan["t_col"], scan["t_dev"], 78,
                       np.random.default_rng(1), rays=LidarRays.from_info(info), noise=OS1_NOISE)


def test_noisy_packets_hold_the_reported_ranges(info: core.SensorInfo, noisy) -> None:
    frame, truth = noisy
    decoded, _, _ = _decode(info, scan_packets(info, frame))
    rng_mm = decoded.field(core.ChanField.RANGE).astype(np.uint32)
    np.testing.assert_array_equal(rng_mm, truth.range_mm)  # what truth says the packets hold, bit for bit
    assert rng_mm.max() <= RNG19_MAX_MM
    np.testing.assert_array_equal(rng_mm > 0, truth.return_status == RETURN_OK)
    ret = rng_mm > 0
    assert 0.5 < ret.mean() < 0.98
    # the noise is a range error only: the decoded points lie on the true beams, off by the range noise
    err = np.abs(rng_mm[ret] / 1000.0 - truth.range_m[ret])
    assert err.max() < 6 * OS1_NOISE.range_std_far_m
    assert (decoded.field(core.ChanField.REFLECTIVITY)[~ret] == 0).all()
    assert (decoded.field(core.ChanField.SIGNAL)[~ret] == 0).all()


def test_noise_statistics_match_the_preset(noisy) -> None:
    """Std per range band within +-20 % of the preset's value, zero mean, the drop-out rate, the limits."""
    _, truth = noisy
    noise = OS1_NOISE
    ret = truth.range_mm > 0
    err = truth.range_mm.astype(np.float64) / 1000.0 - truth.range_m
    near = ret & (truth.range_m <= noise.near_range_m)
    far = ret & (truth.range_m > noise.near_range_m)
    assert near.sum() > 5000 and far.sum() > 2000
    for band, std in ((near, noise.range_std_near_m), (far, noise.range_std_far_m)):
        assert np.std(err[band]) == pytest.approx(std, rel=0.2)
        assert abs(np.mean(err[band])) < 0.1 * std
    status = truth.return_status
    candidates = (status == RETURN_OK) | (status == RETURN_DROPOUT)  # returns the sensor would have had
    rate = (status == RETURN_DROPOUT).sum() / candidates.sum()
    assert rate == pytest.approx(noise.dropout_rate, rel=0.2)
    # no return beyond the range limit or at grazing incidence; the grazing cutoff does remove returns
    assert (truth.range_m[ret] <= noise.max_range_m).all() and (truth.range_mm[ret] <= noise.max_range_m * 1000).all()
    assert (truth.range_m[ret] >= noise.min_range_m).all()
    cutoff = np.cos(np.deg2rad(noise.grazing_cutoff_deg))
    assert (truth.cos_incidence[ret] >= cutoff).all()
    grazing = np.isfinite(truth.range_m) & (truth.cos_incidence < cutoff)
    assert grazing.sum() > 100 and (status[grazing] != RETURN_OK).all()
    assert (status[~np.isfinite(truth.range_m)] == RETURN_NO_SURFACE).all()


def test_measure_ranges_is_seeded_and_keeps_the_field_limits() -> None:
    true = np.array([[0.3, 0.6, 10.0, 119.99, 125.0, np.inf, 50.0, 600.0]])
    cos = np.array([[1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.01, 1.0]])
    a = measure_ranges(true, cos, OS1_NOISE, np.random.default_rng(5))
    b = measure_ranges(true, cos, OS1_NOISE, np.random.default_rng(5))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    mm, status = a
    assert mm.dtype == np.uint32 and status.dtype == np.uint8
    assert status[0, 0] == RETURN_OUT_OF_RANGE and status[0, 4] == RETURN_OUT_OF_RANGE
    assert status[0, 5] == RETURN_NO_SURFACE and status[0, 6] == RETURN_GRAZING and status[0, 7] == RETURN_OUT_OF_RANGE
    assert (mm[status != RETURN_OK] == 0).all() and (mm[status == RETURN_OK] >= 1).all()
    exact, st = measure_ranges(true, cos, EXACT_LIDAR, np.random.default_rng(5))
    np.testing.assert_array_equal(exact[st == RETURN_OK], np.rint(true[st == RETURN_OK] * 1000).astype(np.uint32))


def test_input_checks(info: core.SensorInfo, scan: dict) -> None:
    with pytest.raises(ValueError, match="column_t_dev_ns"):
        render_scan(
            scan["world"],
            info,
            BODY_T_LIDAR,
            scan["traj"],
            scan["t_col"],
            scan["t_dev"][:10],
            1,
            np.random.default_rng(0),
        )
