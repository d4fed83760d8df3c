"""End-to-end checks of `octo simulate`: third-party decoders agree with truth, determinism, faults."""

from __future__ import annotations

import json
from pathlib import Path

import av
import cantools
import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from app.cli import octo
from pipeline.bags import BagReader
from pipeline.errors import BagTruncatedError
from pipeline.rig_bundle import load_rig
from pipeline.shards import open_shards
from stages.simulate.presets import get_preset

import evt3  # isort: skip  (the independent PyPI decoder)


def _truth(run: Path, stream: str):
    return open_shards(run, stage="simulate").read_table(f"truth/{stream}").to_pydict()


def _bag_counts(run: Path) -> dict[str, int]:
    return open_shards(run, stage="simulate").streams["bag"]["counts"]


def test_rosbags_and_mcap_ros2_read_every_message(mini_run: Path) -> None:
    counts = _bag_counts(mini_run)
    expected_topics = {
        "/cam_sync/cam0/image_raw/ffmpeg",
        "/cam_sync/cam0/meta",
        "/event_camera_0/events",
        "/from_can_bus",
        "/lidar_packets",
        "/ouster_time_status",
        "/ublox_gps_node/fix",
        "/vectornav/imu",
        "/vectornav/raw/time",
    }
    assert set(counts) == expected_topics
    with BagReader(mini_run / "bag") as bag:
        assert {k: v.count for k, v in bag.topics.items()} == counts
        n = sum(1 for _ in bag.messages(raw=False))
    assert n == sum(counts.values())
    with (mini_run / "bag" / "bag.mcap").open("rb") as f:
        seen: dict[str, int] = {}
        for _, channel, _, _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert seen == counts
    size_mb = (mini_run / "bag" / "bag.mcap").stat().st_size / 1e6
    assert size_mb < 200  # the issue bounds the 15 s mini bag at 200 MB


def test_ouster_sdk_decodes_every_packet_into_complete_frames_matching_truth(mini_run: Path) -> None:
    from ouster.sdk import core

    info = core.SensorInfo((mini_run / "rig" / "ouster_metadata.json").read_text())
    pf = core.PacketFormat(info)
    batcher = core.FrameBatcher(info)
    packet = core.LidarPacket(pf.lidar_packet_size)
    frame = core.LidarFrame(info)
    frames = []
    with BagReader(mini_run / "bag") as bag:
        for msg in bag.messages(["/lidar_packets"], raw=False):
            assert len(msg.data.buf) == pf.lidar_packet_size
            np.asarray(packet.buf)[:] = msg.data.buf
            if batcher.batch(packet, frame):
                frames.append(frame)
                frame = core.LidarFrame(info)
    index = _truth(mini_run, "lidar/index")
    assert len(frames) == len(index["frame_id"]) - 1  # the batcher releases a frame when the next one starts
    shards = open_shards(mini_run, stage="simulate")
    noise = get_preset("mini").lidar.noise
    errs: dict[bool, list[np.ndarray]] = {True: [], False: []}
    n_status = np.zeros(5, np.int64)
    for fr in frames:
        truth = shards.npz("truth/lidar/scans", f"scan_{fr.frame_id:06d}")
        assert fr.complete() and (np.asarray(fr.status) & 1).all()
        np.testing.assert_array_equal(np.asarray(fr.timestamp).astype(np.int64), truth["column_t_dev_ns"])
        rng_mm = fr.field(core.ChanField.RANGE).astype(np.int64)
        np.testing.assert_array_equal(rng_mm, truth["range_mm"])  # the packets hold the reported (noisy) ranges
        true_m = truth["range_m"].astype(np.float64)
        status = truth["return_status"]
        returned = rng_mm > 0
        np.testing.assert_array_equal(returned, status == 0)
        assert returned.mean() > 0.5  # a rich scene: most beams hit something
        # within the noise model: the range differs from the exact one by the Gaussian noise (< 6 sigma)
        err_m = rng_mm[returned] / 1000.0 - true_m[returned]
        assert np.abs(err_m).max() <= 6 * noise.range_std_far_m
        assert true_m[returned].max() <= noise.max_range_m and rng_mm.max() <= noise.max_range_m * 1000
        near = true_m[returned] <= noise.near_range_m
        errs[True].append(err_m[near])
        errs[False].append(err_m[~near])
        n_status += np.bincount(status.ravel(), minlength=5)[:5]
    std_near, std_far = (float(np.std(np.concatenate(errs[k]))) for k in (True, False))
    dropout = n_status[4] / (n_status[0] + n_status[4])
    print(f"mini LiDAR noise: std {std_near * 1e3:.2f} mm (<= {noise.near_range_m:.0f} m), {std_far * 1e3:.2f} mm "
          f"(beyond); drop-out {dropout:.4f}; status counts {n_status.tolist()}")
    assert std_near == pytest.approx(noise.range_std_near_m, rel=0.2)
    assert std_far == pytest.approx(noise.range_std_far_m, rel=0.2)
    assert dropout == pytest.approx(noise.dropout_rate, rel=0.2)
    assert n_status[3] > 0  # grazing returns are removed


def _event_packets(run: Path, topic: str) -> bytes:
    with BagReader(run / "bag") as bag:
        return b"".join(bytes(m.data.events) for m in bag.messages([topic], raw=False))


def test_evt3_pypi_decoder_gives_exactly_the_true_event_stream(mini_run: Path, tmp_path: Path) -> None:
    raw = tmp_path / "cam.raw"
    raw.write_bytes(_event_packets(mini_run, "/event_camera_0/events"))
    cd, trig = evt3.decode_file_with_triggers(str(raw))
    truth = _truth(mini_run, "event_camera_0/cd")
    assert len(truth["t_us"]) > 100_000
    np.testing.assert_array_equal(np.asarray(cd.t).astype(np.int64), truth["t_us"])
    np.testing.assert_array_equal(np.asarray(cd.x), truth["x"])
    np.testing.assert_array_equal(np.asarray(cd.y), truth["y"])
    np.testing.assert_array_equal(np.asarray(cd.p), truth["p"])
    assert np.diff(truth["t_us"]).min() >= 0 and max(truth["t_us"]) > 1 << 24  # crosses the 24-bit rollover
    ttruth = _truth(mini_run, "event_camera_0/trigger")
    np.testing.assert_array_equal(np.asarray(trig.timestamp).astype(np.int64), ttruth["t_us"])
    np.testing.assert_array_equal(np.asarray(trig.value), ttruth["edge"])
    np.testing.assert_array_equal(np.asarray(trig.id), ttruth["id"])


def test_pyav_decodes_every_hevc_packet(mini_run: Path) -> None:
    frames_truth = _truth(mini_run, "cam0/frames")
    codec = av.CodecContext.create("hevc", "r")
    decoded, keyframes = [], 0
    with BagReader(mini_run / "bag") as bag:
        for msg in bag.messages(["/cam_sync/cam0/image_raw/ffmpeg"], raw=False):
            assert msg.data.encoding.split(";")[0] == "hevc"
            keyframes += msg.data.flags & 1
            pkt = av.Packet(bytes(msg.data.data))
            pkt.pts = msg.data.pts
            decoded += [f.pts for f in codec.decode(pkt)]
    decoded += [f.pts for f in codec.decode(None)]
    assert decoded == frames_truth["frame"]
    assert keyframes == -(-len(decoded) // 15)


def test_cantools_decodes_every_frame_to_the_true_values(mini_run: Path) -> None:
    rig = load_rig(mini_run / "rig")
    db = cantools.database.load_file(str(rig.file(rig.rig.sensors["can"].dbc)))
    truth = _truth(mini_run, "can")
    with BagReader(mini_run / "bag") as bag:
        frames = [m.data for m in bag.messages(["/from_can_bus"], raw=False)]
    assert len(frames) == len(truth["t_ns"])
    # The bag is in record order, truth in generation order: match by (id, counter-free values) per message.
    by_id: dict[int, list[dict]] = {}
    for f in frames:
        by_id.setdefault(f.id, []).append(
            db.decode_message(f.id, bytes(f.data[: f.dlc]), decode_choices=False)
        )
    for frame_id, decoded in by_id.items():
        msg_def = db.get_message_by_frame_id(frame_id)
        rows = [i for i, fid in enumerate(truth["frame_id"]) if fid == frame_id]
        assert len(rows) == len(decoded)
        for sig in msg_def.signals:
            want = np.sort(np.array([truth[f"{msg_def.name}.{sig.name}"][i] for i in rows]))
            got = np.sort(np.array([d[sig.name] for d in decoded], dtype=np.float64))
            np.testing.assert_allclose(
                got, want, atol=sig.scale / 2 + 1e-9, err_msg=f"{msg_def.name}.{sig.name}"
            )


def test_imu_truth_is_physical(mini_run: Path) -> None:
    imu = _truth(mini_run, "imu")
    t = np.array(imu["t_ns"])
    assert np.all(np.diff(t) > 0)
    rest = t < t[0] + 400_000_000  # the drive starts at rest
    acc = np.stack([imu[f"accel_true_mps2_{a}"] for a in "xyz"], 1)
    np.testing.assert_allclose(acc[rest], np.tile([0.0, 0.0, 9.80665], (rest.sum(), 1)), atol=1e-6)
    noise = (
        acc
        - np.stack([imu[f"accel_mps2_{a}"] for a in "xyz"], 1)
        + np.stack([imu[f"accel_bias_mps2_{a}"] for a in "xyz"], 1)
    )
    assert 0.015 < noise.std() < 0.04  # 1.4e-3 m/s^2/sqrt(Hz) at 400 Hz = 0.028 m/s^2
    with BagReader(mini_run / "bag") as bag:
        times = [m.data for m in bag.messages(["/vectornav/raw/time"], raw=False)]
    np.testing.assert_array_equal([m.timestartup for m in times], sorted(imu["t_dev_ns"]))


def test_truth_trajectory_covers_every_sample_the_bag_holds(mini_run: Path) -> None:
    """The last scan starts before the recording's end and fires its columns up to a scan period after it; the
    last frames are exposed after it: the trajectory must reach them all (issue 22, item 3)."""
    traj_t = np.array(_truth(mini_run, "trajectory")["t_ns"])
    assert np.all(np.diff(traj_t) == 1_000_000)
    latest = {"lidar columns": max(_truth(mini_run, "lidar/index")["last_column_t_ns"]),
              "imu": max(_truth(mini_run, "imu")["t_ns"]), "gps": max(_truth(mini_run, "gps")["t_ns"]),
              "can": max(_truth(mini_run, "can")["t_ns"])}
    frames = _truth(mini_run, "cam0/frames")
    latest["cam0 exposure end"] = max(np.array(frames["t_trigger_ns"]) + np.array(frames["exposure_us"]) * 1000)
    for what, t in latest.items():
        assert traj_t[0] <= t <= traj_t[-1], (what, t, traj_t[-1])
    assert traj_t[-1] - max(latest.values()) < 1_000_000  # and no further than the next ms


def test_flir_line_status_marks_the_frames_exposed_during_coded_pulses(mini_run: Path) -> None:
    frames = _truth(mini_run, "cam0/frames")
    pulses = _truth(mini_run, "pulses")
    with BagReader(mini_run / "bag") as bag:
        msgs = [m.data for m in bag.messages(["/cam_sync/cam0/meta"], raw=False)]
    meta = sorted((m.camera_time, m.line_status) for m in msgs)
    assert [c for c, _ in meta] == sorted(frames["camera_time_ns"])
    by_camera_time = dict(zip(frames["camera_time_ns"], frames["t_trigger_ns"], strict=True))
    high_trig = sorted(by_camera_time[c] for c, status in meta if status & 4)
    trig = np.array(frames["t_trigger_ns"])
    end = trig + np.array(frames["exposure_us"]) * 1000
    expected = set()
    for line, k, rise, fall in zip(pulses["line"], pulses["k"], pulses["rise_ns"], pulses["fall_ns"], strict=True):
        if line != "RGB_1HZ":
            continue
        if k != -2:  # a real pulse: exactly the frame triggered on its rising edge sees it (10 ms pulses)
            expected.update(trig[trig == rise].tolist())
        else:  # a 1 ms spurious pulse shows only if a frame's exposure ends inside it
            expected.update(trig[(end >= rise) & (end < fall)].tolist())
    assert high_trig == sorted(expected)
    coded = [k for k, line in zip(pulses["k"], pulses["line"], strict=True) if line == "RGB_1HZ" and k > 0]
    assert sorted(set(coded)) == [1, 2, 3, 4, 5, 6]  # the first block's coded run is inside the recording


def _file_bytes(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_bytes_and_other_seeds_differ(
    tmp_path: Path, sync_dropped_run: Path, sync_faults_run: Path
) -> None:
    from stages.simulate.presets import get_preset
    from stages.simulate.run import simulate

    params = open_shards(sync_dropped_run).manifest["params"]  # the suite-wide run once more, same everything
    again = tmp_path / "again"
    simulate(get_preset("sync", params["preset"]["duration_s"]), params["seed"], tuple(params["faults"]), again)
    assert _file_bytes(again) == _file_bytes(sync_dropped_run)  # bag, rig, truth and manifest, byte for byte
    clocks = [_truth(r, "clocks/imu")["t_dev_ns"][0] for r in (sync_dropped_run, sync_faults_run)]  # seeds 3, 2
    assert clocks[0] != clocks[1]


def test_pixel_less_recording_keeps_every_timing_topic_and_the_same_seed_gives_the_same_bytes(tmp_path: Path) -> None:
    """`camera_pixels=False`: the LiDAR is rendered (with its noise), the cameras publish timing and metadata only;
    two runs with one seed are byte-identical (the LiDAR noise is seeded)."""
    from stages.simulate.run import simulate

    preset = get_preset("mini", 8.0).with_camera_pixels(False)
    counts = simulate(preset, 1, (), tmp_path / "a")
    simulate(preset, 1, (), tmp_path / "b")
    assert _file_bytes(tmp_path / "a") == _file_bytes(tmp_path / "b")
    assert "/cam_sync/cam0/image_raw/ffmpeg" not in counts
    assert counts["/cam_sync/cam0/meta"] == 500 and counts["/lidar_packets"] == 80 * 64
    for topic in ("/event_camera_0/events", "/vectornav/imu", "/vectornav/raw/time", "/ouster_time_status",
                  "/ublox_gps_node/fix", "/from_can_bus"):
        assert counts[topic] > 0, topic
    run = open_shards(tmp_path / "a", stage="simulate")
    assert run.manifest["params"]["preset"]["camera_pixels"] is False
    assert run.streams["bag"]["info"]["camera_pixels"] is False
    assert "truth/cam0/depth_flow" not in run.streams
    assert run.read_table("truth/event_camera_0/cd").num_rows == 0
    assert run.read_table("truth/event_camera_0/trigger").num_rows > 0
    scan = run.npz("truth/lidar/scans", f"scan_{_truth(tmp_path / 'a', 'lidar/index')['frame_id'][40]:06d}")
    hit = scan["range_mm"] > 0
    assert (scan["range_mm"][hit] != np.rint(scan["range_m"][hit] * 1000)).mean() > 0.9  # noisy, not exact


def test_sync_faults_appear_in_the_bag_as_documented(sync_faults_run: Path) -> None:
    applied = json.loads((sync_faults_run / "truth" / "faults.json").read_text())
    pulses = _truth(sync_faults_run, "pulses")
    lines_by_second = {}
    for line, second, k in zip(pulses["line"], pulses["second"], pulses["k"], strict=True):
        if k != -2:
            lines_by_second.setdefault(second, set()).add(line)
    assert applied["missed_pps"]["seconds"] == [8]
    assert 8 not in lines_by_second and {7, 9} <= set(lines_by_second)
    spurious = {
        line: sum(1 for ln, k in zip(pulses["line"], pulses["k"], strict=True) if ln == line and k == -2)
        for line in ("EVENT", "IMU", "RGB_1HZ")
    }
    assert spurious == {"EVENT": 3, "IMU": 3, "RGB_1HZ": 3}
    trig = _truth(sync_faults_run, "event_camera_1/trigger")
    assert sum(1 for k in trig["k"] if k == -2) == 6  # both edges of each spurious pulse reach the camera
    with BagReader(sync_faults_run / "bag") as bag:
        syncin = [m.data.syncincnt for m in bag.messages(["/vectornav/raw/time"], raw=False)]
        n_imu = bag.topics["/vectornav/imu"].count
    imu_pulses = sum(1 for ln in pulses["line"] if ln == "IMU")
    assert syncin[-1] == imu_pulses  # every edge, spurious ones included, resets timesyncin
    imu = _truth(sync_faults_run, "imu")
    assert n_imu == sum(imu["recorded"]) < len(imu["recorded"]) * 0.99
    assert len(applied["dropped_messages"]["/vectornav/imu"]) == len(imu["recorded"]) - n_imu
    gps = _truth(sync_faults_run, "gps")
    assert _bag_counts(sync_faults_run)["/ublox_gps_node/fix"] == sum(gps["recorded"])


def test_truncated_final_chunk_is_salvageable(sync_truncated_run: Path) -> None:
    out = sync_truncated_run
    applied = json.loads((out / "truth" / "faults.json").read_text())["truncated_final_chunk"]
    written = sum(_bag_counts(out).values())
    read = 0
    with BagReader(out / "bag") as bag, pytest.raises(BagTruncatedError) as info:
        for msg in bag.messages():
            assert msg.log_time_ns < applied["lost_from_log_time_ns"] + 10**9
            read += 1
    assert info.value.offset == applied["chunk_start_offset"] and 0 < read < written


def test_rendered_faults_appear_in_the_bag_as_documented(mini_faults_run: Path, tmp_path: Path) -> None:
    applied = json.loads((mini_faults_run / "truth" / "faults.json").read_text())
    index = _truth(mini_faults_run, "lidar/index")
    lost = [p - r for p, r in zip(index["packets"], index["packets_recorded"], strict=True)]
    assert sum(lost) == 24 and len(applied["lidar_packet_loss"]["packet_indices"]) == 24
    assert _bag_counts(mini_faults_run)["/lidar_packets"] == sum(index["packets_recorded"])
    span = applied["evt3_time_high_corruption"]["t_us_range"]
    raw = tmp_path / "cam.raw"
    raw.write_bytes(_event_packets(mini_faults_run, "/event_camera_0/events"))
    cd = evt3.decode_bytes(raw.read_bytes(), 320, 240)
    truth = np.array(_truth(mini_faults_run, "event_camera_0/cd")["t_us"])
    assert len(cd.t) == truth.size
    before = truth < span[0]
    np.testing.assert_array_equal(np.asarray(cd.t)[before], truth[before])  # clean up to the corruption
    inside = (truth >= span[0]) & (truth < span[1])
    assert (
        inside.sum() > 1000 and np.mean(np.asarray(cd.t)[inside] != truth[inside]) > 0.5
    )  # mis-timed by a naive decoder


def test_octo_info_reports_rates_and_bytes(mini_run: Path) -> None:
    result = CliRunner().invoke(octo, ["info", str(mini_run / "bag")])
    assert result.exit_code == 0, result.output
    rows = {ln.split()[0]: ln.split() for ln in result.output.splitlines() if ln.startswith("/")}
    assert abs(float(rows["/vectornav/imu"][3]) - 400.0) < 1.0
    assert abs(float(rows["/cam_sync/cam0/meta"][3]) - 100.0) < 0.5
    assert abs(float(rows["/lidar_packets"][3]) - 640.0) < 10.0


def test_bad_simulate_arguments_are_clear_errors_and_leave_nothing(tmp_path: Path) -> None:
    from pipeline.errors import ConfigError

    runner = CliRunner()
    out = tmp_path / "x"
    for args, message in ((["--preset", "mini", "--duration", "5"], "needs at least 8 s"),
                          (["--preset", "sync", "--faults", "cold"], "unknown fault 'cold'"),
                          (["--preset", "sync", "--duration", "8", "--faults", "spurious_edges"], "--duration 13"),
                          (["--preset", "full", "--no-camera-pixels", "--duration", "5"], "needs at least 8 s")):
        result = runner.invoke(octo, ["simulate", "--seed", "0", *args, "--out", str(out)])
        assert isinstance(result.exception, ConfigError) and message in str(result.exception), result.output
    result = runner.invoke(octo, ["simulate", "--preset", "huge", "--seed", "0", "--out", str(out)])
    assert result.exit_code == 2 and "huge" in result.output  # click refuses a preset that is not a choice
    assert not out.exists() and not list(tmp_path.glob(".x.partial-*"))


def test_the_rig_bundle_records_the_firmware_protocol(mini_run: Path) -> None:
    import dataclasses

    import yaml

    from schemas.rig import PpsProtocol

    doc = yaml.safe_load((mini_run / "rig" / "rig.yaml").read_text())
    assert doc["pps"] == dataclasses.asdict(PpsProtocol())  # every field, as the firmware model ran it
    assert load_rig(mini_run / "rig").rig.pps == PpsProtocol()
    assert open_shards(mini_run).manifest["params"]["pps"] == doc["pps"]
