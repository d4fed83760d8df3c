"""Decode-stage building blocks: stream naming and routing, gap counting, sensor-order restoration."""

from __future__ import annotations

import heapq
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.rig_bundle import load_rig
from stages.decode.reorder import ReorderBuffer
from stages.decode.router import TopicRouter, topic_stream_name
from stages.decode.writers.topic_stats import GapCounter, TopicLog

RIG = {
    "name": "test", "pps": {}, "host_clock_filter": {"r_std_s": 0.025, "q_diag": [1e-6, 1e-9]},
    "sensors": {
        "cam1": {"kind": "flir_camera", "topic": "/cam_sync/cam1/image_raw/ffmpeg", "role": "left",
                 "msgtype": "ffmpeg_image_transport_msgs/msg/FFMPEGPacket", "body_T_sensor": np.eye(4).ravel().tolist(),
                 "extra_topics": {"meta": "/cam_sync/cam1/meta"}, "sync": {"kind": "flir_line_status"}},
        "lidar": {"kind": "ouster_lidar", "topic": "/lidar_packets", "role": "lidar",
                  "msgtype": "ouster_sensor_msgs/msg/PacketMsg", "body_T_sensor": np.eye(4).ravel().tolist(),
                  "extra_topics": {"time_status": "/ouster_time_status"}, "sync": {"kind": "ouster_sync_pulse_in"}},
    },
}


def test_topic_stream_name() -> None:
    assert topic_stream_name("/event_camera/events") == "event_camera.events"
    assert topic_stream_name("/imu") == "imu" and topic_stream_name("fix") == "fix"


def test_router_with_rig_names_streams_and_tables(tmp_path: Path) -> None:
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(RIG))
    router = TopicRouter(load_rig(tmp_path))
    video = router.route("/cam_sync/cam1/image_raw/ffmpeg", "ffmpeg_image_transport_msgs/msg/FFMPEGPacket")
    meta = router.route("/cam_sync/cam1/meta", "flir_camera_msgs/msg/ImageMetaData")
    status = router.route("/ouster_time_status", "ouster_http_node/msg/TimeStatus")
    assert video is not None and meta is not None and status is not None
    assert (video.stream, video.table, video.stream_type, video.spec.role) == ("cam1", "frames", "flir_camera", "left")
    assert (meta.stream, meta.table) == ("cam1", "meta")
    assert (status.stream, status.table, status.sensor) == ("lidar", "time_status", "lidar")
    # a topic the rig does not name is decoded as without a rig; unknown types are not routed
    other = router.route("/vectornav/imu_uncompensated", "sensor_msgs/msg/Imu")
    assert other is not None and (other.stream, other.table, other.sensor) == ("vectornav.imu_uncompensated",
                                                                              "imu", None)
    assert router.route("/lf/lowstate", "unitree_go/msg/LowState") is None
    topics = {"/cam_sync/cam1/meta": "flir_camera_msgs/msg/ImageMetaData",
              "/cam_sync/cam0/meta": "flir_camera_msgs/msg/ImageMetaData"}
    assert router.meta_partner(video, topics) == "/cam_sync/cam1/meta"


def test_router_without_rig_pairs_video_with_meta_of_its_namespace() -> None:
    router = TopicRouter(None)
    video = router.route("/cam_sync/cam0/image_raw/ffmpeg", "ffmpeg_image_transport_msgs/msg/FFMPEGPacket")
    assert video is not None and video.stream == "cam_sync.cam0.image_raw.ffmpeg"
    meta = "flir_camera_msgs/msg/ImageMetaData"
    topics = {"/cam_sync/cam0/meta": meta, "/cam_sync/cam1/meta": meta, "/meta": meta}
    assert router.meta_partner(video, topics) == "/cam_sync/cam0/meta"
    assert router.meta_partner(video, {"/cam_sync/cam1/meta": meta, "/meta": meta}) is None


def test_gap_counter_sequence_mode() -> None:
    gaps = GapCounter("sequence")
    for value in [0, 1, 2, 5, 6, 6, 7, 10]:
        gaps.add(value)
    info = gaps.info()
    assert (info["gaps"], info["missing"], info["backward_steps"]) == (2, 4, 1)
    assert info["listed"] == [[2, 5, 2], [7, 10, 2]]


def test_gap_counter_time_mode_counts_missing_messages() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(2000) * 2_500_000 + rng.integers(-200_000, 200_000, 2000)  # 400 Hz with 0.2 ms jitter
    drop = np.zeros(2000, bool)
    drop[[10, 500, 501, 502, 1500]] = True  # one inside the warm-up, a run of three, one late
    gaps = GapCounter("time")
    for value in t[~drop]:
        gaps.add(int(value))
    info = gaps.info()
    assert (info["gaps"], info["missing"], info["backward_steps"]) == (3, 5, 0)
    assert info["period"] == pytest.approx(2_500_000, rel=0.01)


def test_gap_counter_short_series_settles_at_the_end() -> None:
    gaps = GapCounter("time")
    for value in (0, 100, 200, 400, 500):
        gaps.add(value)
    assert gaps.info()["missing"] == 1


def test_topic_log_records_skips_and_rate() -> None:
    log = TopicLog("/t", "sensor_msgs/msg/Imu", "s/imu", gaps=None)
    for i in range(11):
        log.seen(1_000_000_000 + i * 100_000_000)
    log.skip("malformed", 3, "odd")
    log.skip("malformed", 7)
    info = log.info()
    assert info["rate_hz"] == pytest.approx(10.0) and info["messages"] == 11
    assert info["skipped"] == {"malformed": {"count": 2, "indices": [3, 7], "first_detail": "odd"}}


def test_reorder_buffer_restores_order_within_the_window() -> None:
    rng = np.random.default_rng(1)
    n = 2000
    sample_ns = np.arange(n) * 1_000_000
    arrival_ns = sample_ns + rng.lognormal(np.log(3e6), 0.5, n).astype(np.int64)  # arrival order != sample order
    order = np.argsort(arrival_ns, kind="stable")
    buf = ReorderBuffer(window_ns=100_000_000)
    out = []
    for k in order:
        out += buf.push(int(k), int(arrival_ns[k]), int(k))
    out += buf.drain()
    assert out == list(range(n)) and buf.late == 0 and buf.reordered > 100


def test_reorder_buffer_counts_messages_later_than_the_window() -> None:
    buf = ReorderBuffer(window_ns=10)
    out = []
    for key, t in [(0, 0), (1, 1), (2, 2), (3, 100), (1, 101), (4, 102)]:
        out += buf.push(key, t, key)
    out += buf.drain()
    assert out == [0, 1, 2, 1, 3, 4] and buf.late == 1


def test_reorder_buffer_keeps_keyless_items_in_place() -> None:
    buf = ReorderBuffer(window_ns=10)
    out = []
    for key, t, item in [(5, 0, "a"), (None, 1, "b"), (6, 2, "c")]:
        out += buf.push(key, t, item)
    assert out + buf.drain() == ["a", "b", "c"]


def _reference_release(pushes: list[tuple[int | None, int]], window_ns: int, max_items: int) -> list[int]:
    """The release order by definition: one heap of (key, arrival); late items out at once."""
    heap: list[tuple[int, int, int]] = []
    out: list[int] = []
    max_key = released = newest = None
    for n, (key, t) in enumerate(pushes):
        key = (max_key if max_key is not None else 0) if key is None else key
        newest = t if newest is None else max(newest, t)
        if released is not None and key < released:
            out.append(n)
        else:
            max_key = key if max_key is None else max(max_key, key)
            heapq.heappush(heap, (key, n, t))
        while heap and (len(heap) > max_items or heap[0][2] < newest - window_ns):
            released, item, _ = heapq.heappop(heap)
            out.append(item)
    return out + [heapq.heappop(heap)[1] for _ in range(len(heap))]


@pytest.mark.parametrize("seed", range(20))
def test_reorder_buffer_releases_in_the_defined_order(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 400
    keys = np.arange(n) + rng.integers(-6, 7, n) * (rng.random(n) < 0.2)  # runs in order, some out of it
    times = np.cumsum(rng.integers(0, 3, n))
    pushes = [(None if rng.random() < 0.05 else int(k), int(t)) for k, t in zip(keys, times, strict=True)]
    window_ns, max_items = int(rng.integers(1, 12)), int(rng.integers(2, 30))
    buf = ReorderBuffer(window_ns=window_ns, max_items=max_items)
    out = [item for n_, (key, t) in enumerate(pushes) for item in buf.push(key, t, n_)] + buf.drain()
    assert out == _reference_release(pushes, window_ns, max_items)
    assert buf.reordered > 0 and sorted(out) == list(range(n))
