"""Decode stage end to end on a simulated mini recording, every stream checked against the simulator's truth.

One 8 s `mini` bag (seed 0) is generated per module with the faults that need rendered data --
`lidar_packet_loss`, `evt3_time_high_corruption` and `dropped_messages` -- so the same pass also shows each
fault decoded as described: an incomplete scan recorded, a quarantined span with the clean events exact, gaps
counted. Outside the faults every stream equals the truth exactly. (About 1.5 min, mostly the simulator.)
"""

from __future__ import annotations

import json
from pathlib import Path

import cantools
import evt3
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.bags import BagReader
from pipeline.shards import ShardSet, open_shards
from stages.decode.api import (
    DecodedVideo,
    iter_cd_events,
    iter_lidar_scans,
    lidar_imu,
    lidar_metadata,
    lidar_scan_count,
    lidar_scan_index,
    open_decoded,
    read_can_frames,
    read_can_signals,
    read_triggers,
    streams_of_type,
    video_path,
)
from stages.decode.codecs.hevc import VideoReader
from stages.decode.params import DecodeParams
from stages.decode.stage import run

pytestmark = pytest.mark.slow
FAULTS = ("lidar_packet_loss", "evt3_time_high_corruption", "dropped_messages")
CAM, EVCAM = "cam0", "event_camera_0"


@pytest.fixture(scope="module")
def sim(mini_faults_run: Path) -> Path:
    """The shared short mini recording with these faults (tests/conftest.py)."""
    faults = json.loads((mini_faults_run / "truth" / "faults.json").read_text())
    assert set(faults) == set(FAULTS)
    return mini_faults_run


@pytest.fixture(scope="module")
def decoded(sim: Path) -> ShardSet:
    out = sim.parent / "decoded"
    assert run(DecodeParams(), {"bag": sim / "bag", "rig": sim / "rig", "metadata": None}, out) == 0
    return open_shards(out, stage="decode")


def truth(sim: Path, name: str) -> pa.Table:
    return pq.read_table(sim / "truth" / name)


def faults(sim: Path) -> dict:
    return json.loads((sim / "truth" / "faults.json").read_text())


def columns(table: pa.Table, names: list[str]) -> dict[str, np.ndarray]:
    return {n: table[n].to_numpy() for n in names}


def test_manifest_lists_every_stream_with_rig_names(decoded: ShardSet) -> None:
    streams = decoded.streams
    types = {name: streams[name]["info"]["type"] for name in (EVCAM, CAM, "lidar", "imu", "gps", "can")}
    assert types == {EVCAM: "event_camera", CAM: "flir_camera", "lidar": "ouster_lidar", "imu": "vectornav_imu",
                     "gps": "gnss", "can": "can"}
    assert streams[EVCAM]["info"]["role"] == "left" and streams[CAM]["info"]["role"] == "left"
    for name in types:  # the recording is 8 s; the cameras are triggered from main second 0 (5 s of it)
        first, last = streams[name]["info"]["log_time_ns"]
        assert (4.9e9 if name == CAM else 7.7e9) < last - first < (5.1e9 if name == CAM else 8.2e9), name
    assert streams[CAM]["info"]["rate_hz"] == pytest.approx(100, rel=0.01)
    assert streams["imu"]["info"]["rate_hz"] == pytest.approx(400 * (1 - 0.02), rel=0.01)  # 2 % dropped
    assert streams[EVCAM]["info"]["rate_hz"] == pytest.approx(1000, rel=0.02)
    qa = decoded.manifest["qa"]
    assert qa["unknown_topics"] == {} and qa["missing_rig_topics"] == [] and "truncation" not in qa
    # the only input damage is what the three faults did
    assert len(qa["input_damage"]) == 4, qa["input_damage"]


def test_cd_events_exact_and_corrupt_span_quarantined(sim: Path, decoded: ShardSet) -> None:
    names = ["t_us", "x", "y", "p"]
    clean = columns(decoded.read_table(f"{EVCAM}/cd"), names)
    quarantined = columns(decoded.read_table(f"{EVCAM}/quarantine/cd"), names)
    true = columns(truth(sim, f"{EVCAM}/cd"), names)
    n_true, n_clean, n_q = true["t_us"].size, clean["t_us"].size, quarantined["t_us"].size
    assert n_clean + n_q == n_true and n_q > 100_000  # nothing dropped
    # the clean stream is the true stream with one contiguous block taken out, event for event
    i0 = int(np.argmax(clean["t_us"][: n_true] != true["t_us"][: n_clean]))
    i1 = i0 + n_q
    for n in names:
        assert np.array_equal(clean[n][:i0], true[n][:i0]), n
        assert np.array_equal(clean[n][i0:], true[n][i1:]), n
        if n != "t_us":
            assert np.array_equal(quarantined[n], true[n][i0:i1]), n
    spans = decoded.read_table(f"{EVCAM}/quarantine/spans").to_pylist()
    assert len(spans) == 1 and spans[0]["reason"] == "time_high_jump" and spans[0]["n_events"] == n_q
    t_lo, t_hi = spans[0]["t_lo_us"], spans[0]["t_hi_us"]
    assert t_lo <= true["t_us"][i0] and true["t_us"][i1 - 1] <= t_hi  # true times lie inside the span's bounds
    fault_lo, fault_hi = faults(sim)["evt3_time_high_corruption"]["t_us_range"]
    assert t_lo - 4096 <= fault_lo and fault_hi <= t_hi <= fault_hi + 2 * 4096
    info = decoded.streams[EVCAM]["info"]
    assert info["quarantine"]["t_us_range"] == [t_lo, t_hi]
    assert info["evt3_words"]["rollovers"] == 1 and info["t_us_range"][0] < 1 << 24 < info["t_us_range"][1]


def test_cd_events_equal_evt3_pypi_decoder_on_the_same_packets(sim: Path, decoded: ShardSet) -> None:
    packets = []
    with BagReader(sim / "bag") as bag:
        for msg in bag.messages([f"/{EVCAM}/events"], raw=False):
            packets.append((int(msg.data.seq), np.asarray(msg.data.events).tobytes()))
    dec = evt3.Decoder(320, 240)
    parts = [c for c in (dec.feed(p) for _, p in sorted(packets)) if c is not None]
    ref = {"t_us": np.concatenate([np.asarray(c.timestamp) for c in parts]).astype(np.int64),
           "x": np.concatenate([np.asarray(c.x) for c in parts]), "y": np.concatenate([np.asarray(c.y) for c in parts]),
           "p": np.concatenate([np.asarray(c.polarity) for c in parts])}
    clean = columns(decoded.read_table(f"{EVCAM}/cd"), list(ref))
    quarantined = columns(decoded.read_table(f"{EVCAM}/quarantine/cd"), list(ref))
    n_q = quarantined["t_us"].size
    i0 = int(np.argmax(clean["t_us"] != ref["t_us"][: clean["t_us"].size]))
    # evt3 emits every event, trusting the corrupt TIME_HIGH words: the same events in the same order ...
    for n in ("x", "y", "p"):
        assert np.array_equal(np.concatenate([clean[n][:i0], quarantined[n], clean[n][i0:]]), ref[n]), n
    # ... with the same times outside the corrupt span
    assert np.array_equal(clean["t_us"][:i0], ref["t_us"][:i0])
    assert np.array_equal(clean["t_us"][i0:], ref["t_us"][i0 + n_q:])


def test_triggers_equal_truth_outside_the_span(sim: Path, decoded: ShardSet) -> None:
    names = ["t_us", "edge", "id"]
    clean = decoded.read_table(f"{EVCAM}/trigger").to_pylist()
    quarantined = decoded.read_table(f"{EVCAM}/quarantine/trigger").to_pylist()
    true = truth(sim, f"{EVCAM}/trigger").select(names).to_pylist()
    span = decoded.read_table(f"{EVCAM}/quarantine/spans").to_pylist()[0]
    inside = [r for r in true if span["t_lo_us"] < r["t_us"] <= span["t_hi_us"]]
    assert clean == [r for r in true if r not in inside] and len(clean) >= 8
    assert [(q["edge"], q["id"]) for q in quarantined] == [(r["edge"], r["id"]) for r in inside]


def test_packet_table_relates_sensor_time_to_host_time(sim: Path, decoded: ShardSet) -> None:
    packets = decoded.read_table(f"{EVCAM}/packets").to_pydict()
    counts = decoded.streams[EVCAM]["counts"]
    n = decoded.manifest["streams"][EVCAM]["info"]["topics"][f"/{EVCAM}/events"]["messages"]
    assert len(packets["seq"]) == n == counts["packets"]
    assert np.all(np.diff(packets["seq"]) == 1)  # sensor order restored from the bag's record order
    assert sum(packets["n_cd"]) + counts["cd_events_released_at_end"] == counts["cd_events"]
    assert sum(packets["n_quarantined"]) == counts["quarantined_cd_events"] + counts["quarantined_triggers"]
    ok = np.asarray(packets["last_t_us"]) >= 0
    # the driver stamps a packet 0.5 ms after its last word: stamp - sensor time is constant up to clock skew
    offset = (np.asarray(packets["header_stamp_ns"])[ok] - np.asarray(packets["last_t_us"])[ok] * 1000) * 1e-9
    assert np.ptp(offset - np.median(offset)) < 0.02


def test_lidar_scans_equal_truth(sim: Path, decoded: ShardSet) -> None:
    index = lidar_scan_index(decoded, "lidar").to_pydict()
    true = truth(sim, "lidar/index").to_pydict()
    assert index["frame_id"] == true["frame_id"]
    assert index["complete"] == [r == p for r, p in zip(true["packets_recorded"], true["packets"], strict=True)]
    lost = faults(sim)["lidar_packet_loss"]
    incomplete = [f for f, c in zip(index["frame_id"], index["complete"], strict=True) if not c]
    assert incomplete == [lost["frame_id"]]
    assert index["n_missing_packets"] == [p - r for r, p in zip(true["packets_recorded"], true["packets"],
                                                                  strict=True)]
    returned = 0
    assert lidar_scan_count(decoded, "lidar") == len(index["frame_id"])
    for k, (frame_id, scan) in enumerate(zip(index["frame_id"], iter_lidar_scans(decoded, "lidar"), strict=True)):
        assert (scan.scan, scan.frame_id) == (k, frame_id)
        with np.load(sim / "truth" / "lidar" / "scans" / f"scan_{frame_id:06d}.npz") as t:
            range_mm, t_dev = t["range_mm"], t["column_t_dev_ns"]  # the reported (noisy) ranges the packets hold
        hit = scan.range_mm > 0
        returned += int(hit.sum())
        assert np.array_equal(scan.range_mm[hit], range_mm[hit])
        valid = (scan.status & 1).astype(bool)
        assert np.array_equal(scan.t_dev_ns[valid], t_dev[valid])
        assert valid.all() == scan.complete
        assert index["first_t_dev_ns"][k] == t_dev[valid][0] and index["last_t_dev_ns"][k] == t_dev[valid][-1]
    assert returned > 0.5 * 64 * 1024 * len(index["frame_id"])
    counts = decoded.streams["lidar"]["counts"]
    assert counts["dropped_packets"] == len(lost["packet_indices"]) and counts["incomplete_scans"] == 1
    assert lidar_metadata(decoded, "lidar") == json.loads(
        (sim / "rig" / "ouster_metadata.json").read_text())


def test_lidar_time_status_table(sim: Path, decoded: ShardSet) -> None:
    status = decoded.read_table("lidar/time_status").to_pydict()
    true = truth(sim, "lidar/time_status").to_pydict()
    assert status["timestamp_time_ns"] == true["timestamp_time_ns"]
    assert status["sync_pulse_locked"] == true["locked"]
    assert np.all(np.diff(status["diagnostics_count"]) == 1)


def test_video_frames_equal_truth_and_mp4_decodes(sim: Path, decoded: ShardSet) -> None:
    frames = decoded.read_table(f"{CAM}/frames").to_pydict()
    true = truth(sim, f"{CAM}/frames").to_pydict()
    assert frames["frame"] == list(range(len(true["frame"]))) and frames["pts"] == true["frame"]
    assert frames["header_stamp_ns"] == true["header_stamp_ns"]
    assert frames["camera_time_ns"] == true["camera_time_ns"] and frames["exposure_time_us"] == true["exposure_us"]
    assert frames["line_status"] == true["line_status"]
    assert frames["keyframe"][0] and sum(frames["keyframe"]) == -(-len(true["frame"]) // 15)
    meta = decoded.read_table(f"{CAM}/meta").to_pydict()
    assert meta["header_stamp_ns"] == true["header_stamp_ns"]
    with VideoReader(video_path(decoded, CAM), pixel_format="gray") as reader:
        assert reader.num_frames == len(true["frame"])
        assert sum(1 for _ in reader.frames()) == len(true["frame"])


def test_decoded_video_reader_by_index_and_time(decoded: ShardSet) -> None:
    with DecodedVideo(decoded, CAM) as video:
        stamps = video.stamps_ns
        picked = list(video.between(int(stamps[100]), int(stamps[103])))
        assert [row["frame"] for row, _ in picked] == [100, 101, 102]
        assert picked[0][1].shape == (360, 480, 3) and picked[0][1].dtype == np.uint8
        assert np.array_equal(video.frame(101), picked[1][1])
        assert video.row(101)["header_stamp_ns"] == stamps[101]


def test_imu_timegroup_gps_counts_and_gaps(sim: Path, decoded: ShardSet) -> None:
    imu_true = truth(sim, "imu").to_pydict()
    recorded = np.asarray(imu_true["recorded"])
    imu = decoded.read_table("imu/imu").to_pydict()
    assert len(imu["header_stamp_ns"]) == recorded.sum()
    order = np.argsort(imu_true["t_ns"])
    for axis in "xyz":
        expected = np.asarray(imu_true[f"gyro_radps_{axis}"])[order][recorded[order]]
        assert np.array_equal(imu[f"gyro_{axis}_radps"], expected)
    time = decoded.read_table("imu/time").to_pydict()
    assert time["timestartup_ns"] == sorted(imu_true["t_dev_ns"])
    # dropped IMU messages are found as gaps (those between the first and last recorded sample)
    kept = np.flatnonzero(recorded[order])
    interior_drops = int((~recorded[order][kept[0]:kept[-1]]).sum())
    gaps = decoded.streams["imu"]["info"]["topics"]["/vectornav/imu"]["gaps"]
    assert interior_drops > 20 and gaps["missing"] == interior_drops
    assert decoded.streams["imu"]["info"]["topics"]["/vectornav/raw/time"]["gaps"]["missing"] == 0
    gps_true = truth(sim, "gps").to_pydict()
    gps = decoded.read_table("gps/fix").to_pydict()
    kept_gps = [i for i, r in enumerate(gps_true["recorded"]) if r]
    assert len(gps["latitude_deg"]) == len(kept_gps) < len(gps_true["recorded"])
    assert gps["latitude_deg"] == [gps_true["latitude_deg"][i] for i in kept_gps]


def test_can_frames_and_signals_equal_truth(sim: Path, decoded: ShardSet) -> None:
    db = cantools.database.load_file(str(sim / "rig" / "octosense_sim.dbc"))
    true_rows = truth(sim, "can").to_pylist()
    by_payload: dict[tuple[int, bytes], dict] = {}
    for row in true_rows:
        msg = db.get_message_by_frame_id(row["frame_id"])
        data = bytes(msg.encode({s.name: row[f"{msg.name}.{s.name}"] for s in msg.signals}, strict=True))
        by_payload[(row["frame_id"], data.ljust(8, b"\0"))] = row
    frames = read_can_frames(decoded).to_pydict()
    assert len(frames["id"]) == len(true_rows)
    assert all((i, d) in by_payload for i, d in zip(frames["id"], frames["data"], strict=True))
    signals = read_can_signals(decoded).to_pydict()
    assert len(signals["id"]) == len(true_rows)
    for k, (frame_id, data) in enumerate(zip(frames["id"], frames["data"], strict=True)):
        msg, row = db.get_message_by_frame_id(frame_id), by_payload[(frame_id, data)]
        assert signals["header_stamp_ns"][k] == frames["header_stamp_ns"][k]
        for sig in msg.signals:
            name = f"{msg.name}.{sig.name}"
            assert abs(signals[name][k] - row[name]) <= sig.scale / 2 + 1e-9, name
        other = [c for c in signals if "." in c and not c.startswith(msg.name + ".")]
        assert all(np.isnan(signals[c][k]) for c in other)


def test_read_api_finds_streams_and_reads_events_and_can(decoded: ShardSet) -> None:
    assert open_decoded(decoded.directory).manifest == decoded.manifest
    assert streams_of_type(decoded, "event_camera") == [EVCAM] and streams_of_type(decoded, "ouster_lidar") == ["lidar"]
    counts = decoded.streams[EVCAM]["counts"]
    batches = list(iter_cd_events(decoded, EVCAM, columns=["t_us"], batch_rows=100_000))
    assert sum(b.num_rows for b in batches) == counts["cd_events"] and all(b.num_rows <= 100_000 for b in batches)
    assert read_triggers(decoded, EVCAM).num_rows == counts["triggers"]
    assert lidar_imu(decoded, "lidar") is None  # the simulated Ouster sends no IMU packets
    brake = read_can_signals(decoded, columns=["BRAKE.BRAKE_PRESSURE"])
    assert brake.column_names == ["log_time_ns", "header_stamp_ns", "id", "BRAKE.BRAKE_PRESSURE"]
