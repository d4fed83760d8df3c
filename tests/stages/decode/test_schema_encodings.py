"""A valid MCAP whose schemas are `ros2idl` (as rosidl writes them, with #include lines) decodes like the same
messages with `.msg` schemas; a topic whose schema cannot be parsed is damage named by topic, the rest decodes."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
from mcap.writer import Writer

from pipeline.bags import BagReader
from pipeline.shards import open_shards
from stages.decode.api import iter_cd_events, read_triggers
from stages.decode.params import DecodeParams
from stages.decode.stage import run
from tests.pipeline.test_bags import _EVENT_PACKET_IDL

EVT3 = "evt3_ros2_db3_hd_trigger"
CD_SUMS = {"t": 1222326831810000 // 1000, "x": 42078718, "y": 31656267, "p": 41439}  # PROVENANCE.md (t in us)


def test_ros2idl_mcap_decodes_like_the_original_and_names_an_unparseable_topic(fixtures_dir: Path,
                                                                             tmp_path: Path) -> None:
    src = fixtures_dir / EVT3
    with BagReader(src) as bag:
        raw = [(m.topic, m.log_time_ns, bytes(m.data)) for m in bag.messages(raw=True)]
    assert len(raw) == 105
    mcap = tmp_path / "idl.mcap"
    with mcap.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema(name="event_camera_msgs/msg/EventPacket", encoding="ros2idl",
                                data=_EVENT_PACKET_IDL.encode())
        cid = w.register_channel(topic="/event_camera/events", message_encoding="cdr", schema_id=sid)
        bad = w.register_schema(name="my_msgs/msg/Thing", encoding="ros2idl", data=b"module { broken")
        bad_cid = w.register_channel(topic="/thing", message_encoding="cdr", schema_id=bad)
        w.add_message(channel_id=bad_cid, log_time=raw[0][1], publish_time=raw[0][1], data=b"\x00\x01\x00\x00")
        for _, t_ns, data in raw:
            w.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns, data=data)
        w.finish()
    out = tmp_path / "out"
    assert run(DecodeParams(strict=True), {"bag": mcap, "rig": None, "metadata": None}, out) == 1
    manifest = open_shards(out, stage="decode").manifest
    damage = manifest["qa"]["input_damage"]
    assert len(damage) == 1 and damage[0].startswith("topic /thing: not decodable (my_msgs/msg/Thing:")
    assert "1 message(s) skipped" in damage[0] and not any("truncated" in line for line in damage)
    assert manifest["qa"]["input"]["read"] == "indexed"
    cd = pa.Table.from_batches(list(iter_cd_events(out, "event_camera.events")))
    assert cd.num_rows == 82_469
    sums = {k: int(pc.sum(cd[c].cast(pa.int64())).as_py()) for k, c in
            (("t", "t_us"), ("x", "x"), ("y", "y"), ("p", "p"))}
    assert sums == CD_SUMS
    assert read_triggers(out, "event_camera.events").num_rows == 2
