"""Our chunk reader of indexed MCAP files against rosbags' reader: the same messages in the same order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rosbags.highlevel import AnyReader

from pipeline.bags import BagReader
from pipeline.errors import BagError
from schemas.messages import rig_typestore

PACKET = "ouster_sensor_msgs/msg/PacketMsg"


def _write_shuffled_mcap(path: Path, compression: CompressionType, n: int = 600) -> None:
    """Two topics, log times out of order within and across chunks (so chunk time ranges overlap), many equal
    log times (ties within a chunk and across chunks), chunks of a few kB."""
    store = rig_typestore()
    rng = np.random.default_rng(3)
    with path.open("wb") as f:
        w = Writer(f, chunk_size=4096, compression=compression)
        w.start(profile="ros2")
        sid = w.register_schema(name=PACKET, encoding="ros2msg", data=b"uint8[] buf")
        channels = [w.register_channel(topic=t, message_encoding="cdr", schema_id=sid) for t in ("/a", "/b")]
        for i in range(n):
            t = int(rng.integers(0, n // 4)) * 1000 + (i // 50) * 100_000  # drifting forward, shuffled, ties
            data = store.serialize_cdr(store.types[PACKET](buf=np.full(int(rng.integers(1, 300)), i % 251,
                                                                        np.uint8)), PACKET)
            w.add_message(channel_id=channels[i % 3 == 0], log_time=t, publish_time=t, data=bytes(data))
        w.finish()


def _rosbags(path: Path, topics: set[str] | None = None) -> list[tuple[str, int, bytes]]:
    with AnyReader([path], default_typestore=rig_typestore()) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages(connections=conns)]


def _ours(path: Path, topics: set[str] | None = None) -> list[tuple[str, int, bytes]]:
    with BagReader(path) as bag:
        assert bag._chunks is not None, "the chunk reader should take an indexed single-file MCAP"
        return [(m.topic, m.log_time_ns, bytes(m.data)) for m in bag.messages(topics)]


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE])
def test_same_messages_in_the_same_order_as_rosbags(tmp_path: Path, compression: CompressionType) -> None:
    path = tmp_path / "x.mcap"
    _write_shuffled_mcap(path, compression)
    with path.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    spans = sorted((c.message_start_time, c.message_end_time) for c in chunks)
    assert len(chunks) > 10 and any(b[0] <= a[1] for a, b in zip(spans, spans[1:], strict=False))  # overlaps
    ref = _rosbags(path)
    assert len(ref) == 600 and len({t for _, t, _ in ref}) < 600  # ties
    assert _ours(path) == ref
    assert _ours(path, {"/a"}) == _rosbags(path, {"/a"})


def test_mini_bag_reads_as_rosbags_reads_it(mini_run: Path) -> None:
    bag = mini_run / "bag"
    with BagReader(bag) as reader:
        topics = {"/lidar_packets", "/vectornav/imu", "/event_camera_0/events"} & set(reader.topics)
    assert len(topics) == 3
    assert _ours(bag, topics) == _rosbags(bag, topics)


@pytest.mark.parametrize("damage", ["payload", "opcode"])
def test_damaged_chunk_is_a_bag_error_naming_file_and_offset(tmp_path: Path, damage: str) -> None:
    path = tmp_path / "x.mcap"
    _write_shuffled_mcap(path, CompressionType.ZSTD)
    with path.open("rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[5]
    raw = bytearray(path.read_bytes())
    if damage == "payload":
        raw[chunk.chunk_start_offset + chunk.chunk_length - 20] ^= 0xFF  # inside the compressed records
    else:
        raw[chunk.chunk_start_offset] = 0x05
    path.write_bytes(bytes(raw))
    with BagReader(path) as bag, pytest.raises(BagError) as info:
        for _ in bag.messages():
            pass
    assert str(path) in str(info.value) and f"byte {chunk.chunk_start_offset}" in str(info.value)
    assert "damaged" in str(info.value)
