"""`octo decode`: one indexed pass from a rig recording to raw shards in device clocks.

Input: a rosbag2 directory (mcap or sqlite3), a bare `.mcap`, a ROS 1 `.bag`, or an Ouster `.pcap` (LiDAR
only; its metadata JSON defaults to the `.json` with the pcap's stem beside it). The bag is read once, over
every topic of a known type, in record order, and each message is dispatched by topic to its stream writer
(`stages.decode.plan` says which; the writers are `events_stream`, `lidar_stream`, `video_stream`, `tables`,
`can_stream`). Output: one shard directory, `<out>/<stream>/...`, and `<out>/_manifest.json` listing every
stream with its type, sensor and role, counts, time range, rate, gaps and skipped messages; `qa` holds the
input summary (topics, unknown types, truncation, missing rig topics) and `qa.input_damage` the problems found.

Policy on bad input (nothing crashes, nothing disappears silently):

- a truncated/corrupt MCAP: everything readable is decoded; the truncation (byte offset, messages read) is
  recorded;
- a malformed message (undeserialisable, wrong packet size, odd EVT3 byte count, undecodable HEVC packet) is
  skipped and counted with its topic and index; corrupt EVT3 time spans are quarantined (`<stream>/quarantine/`);
- a sensor of the rig whose topic is absent from the bag, and a rig topic whose type differs, are warnings;
- topics of unknown types are listed (`qa.unknown_topics`) and skipped.

Every such problem is a manifest warning and an entry of `qa.input_damage`; `run_decode` returns 0 unless
`strict` is set and input damage was found (then 1). Errors that leave nothing to decode (no such bag, a rig
bundle that does not parse, an unreadable pcap) raise `OctoError`.
"""

from __future__ import annotations

import logging
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.bags import BagReader
from pipeline.errors import BagTruncatedError, ConfigError
from pipeline.shards import ShardWriter
from schemas.rig import RigBundle, load_rig
from stages.decode.dispatch import Dispatcher
from stages.decode.handler import StreamReport
from stages.decode.lidar_stream import LidarStream
from stages.decode.ouster import metadata_beside, read_pcap_packets
from stages.decode.plan import Route, StreamPlanner

log = logging.getLogger(__name__)

STAGE = "decode"
DEFAULT_VIDEO_RATE_HZ = 100  # MP4 time base without a rig: the rig's camera trigger rate
METADATA_MSGTYPE = "std_msgs/msg/String"  # ouster-ros publishes the sensor metadata JSON as a String


def run_decode(bag: Path, out: Path, rig_dir: Path | None, metadata_json: Path | None, strict: bool) -> int:
    """Decode `bag` (bag or pcap) into the shard directory `out`; returns the exit status (see module docstring).

    `rig_dir`: rig bundle (stream names, roles, camera sizes, Ouster metadata, DBC). `metadata_json`: Ouster
    metadata JSON overriding the rig's (and the pcap's neighbour).
    """
    bag, out = Path(bag), Path(out)
    rig = load_rig(rig_dir) if rig_dir is not None else None
    if metadata_json is not None and not Path(metadata_json).is_file():
        raise ConfigError(f"--metadata-json {metadata_json}: no such file; pass the Ouster sensor's metadata JSON")
    params = {"bag": str(bag), "rig": None if rig_dir is None else str(rig_dir),
              "metadata_json": None if metadata_json is None else str(metadata_json), "strict": strict}
    inputs: dict[str, Path] = {}
    if rig_dir is not None:
        inputs["rig"] = Path(rig_dir)
    if metadata_json is not None:
        inputs["metadata_json"] = Path(metadata_json)
    with ShardWriter(out, STAGE, params, inputs) as shards:
        session = _Session(shards, rig, None if metadata_json is None else Path(metadata_json))
        if bag.suffix == ".pcap":
            session.decode_pcap(bag)
        else:
            session.decode_bag(bag)
        session.write_manifest()
        damage = list(session.damage)
    for line in damage:
        log.warning("%s: %s", bag, line)
    return 1 if strict and damage else 0


def _input_summary(path: Path) -> dict[str, Any]:
    """Path, format and byte size of the input (a fingerprint without reading the data twice)."""
    files = sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]
    fmt = "pcap" if path.suffix == ".pcap" else "ros1_bag" if path.suffix == ".bag" else (
        "mcap" if path.suffix == ".mcap" else "rosbag2")
    return {"path": str(path), "format": fmt, "files": {p.name: p.stat().st_size for p in files}}


class _Session:
    """One decode run: the pass over the input, then the manifest."""

    def __init__(self, shards: ShardWriter, rig: RigBundle | None, metadata_json: Path | None) -> None:
        self.shards = shards
        self.rig = rig
        self.metadata_json = metadata_json
        self.planner = StreamPlanner(rig)
        self.damage: list[str] = []
        self.qa: dict[str, Any] = {}
        self.reports: dict[str, StreamReport] = {}
        self.routes: dict[str, list[Route]] = {}
        self._bag_metadata: dict[str, str] = {}  # String topic -> JSON text (ouster-ros /metadata)

    # -------------------------------------------------------------------------------------------- inputs
    def _video_time_base(self) -> Fraction:
        hz = self.rig.rig.pps.trigger_hz if self.rig is not None else DEFAULT_VIDEO_RATE_HZ
        return Fraction(1, int(hz))

    def _lidar_metadata(self, route: Route, pcap: Path | None = None) -> tuple[str, str] | None:
        """(JSON text, source) for a LiDAR route: --metadata-json, the rig's file, the pcap's neighbour, the bag."""
        if self.metadata_json is not None:
            return self.metadata_json.read_text(), str(self.metadata_json)
        if route.spec is not None and route.spec.metadata and self.rig is not None:
            path = self.rig.file(route.spec.metadata)
            return path.read_text(), str(path)
        if pcap is not None:
            path = metadata_beside(pcap)
            return path.read_text(), str(path)
        if self._bag_metadata:
            namespace = route.topic.rsplit("/", 1)[0] + "/"
            topic = next((t for t in sorted(self._bag_metadata) if t.startswith(namespace)), min(self._bag_metadata))
            return self._bag_metadata[topic], f"bag topic {topic}"
        return None

    def _read_bag_metadata(self, bag: BagReader, topics: dict[str, str]) -> None:
        """First message of each String topic named `*/metadata`, when the bag has LiDAR packets."""
        if "ouster_sensor_msgs/msg/PacketMsg" not in topics.values():
            return
        wanted = [t for t, m in topics.items() if m == METADATA_MSGTYPE and t.endswith("metadata")]
        for topic in wanted:
            for msg in bag.messages([topic], raw=False):
                self._bag_metadata[topic] = str(msg.data.data)
                break

    # -------------------------------------------------------------------------------------------- passes
    def decode_bag(self, path: Path) -> None:
        """The one pass over a bag (indexed; sequential salvage for a damaged MCAP)."""
        self.qa["input"] = _input_summary(path)
        with BagReader(path) as bag:
            topics: dict[str, str] = {}
            self.qa["input"]["read"] = "sequential salvage (damaged MCAP)" if bag.is_salvage else "indexed"
            if not bag.is_salvage:
                summary = bag.topics
                topics = {t: s.msgtype for t, s in summary.items()}
                self.qa["input"]["topics"] = {t: {"msgtype": s.msgtype, "messages": s.count}
                                              for t, s in summary.items()}
                self._read_bag_metadata(bag, topics)
            dispatcher = Dispatcher(self.shards, self.planner, self.rig, self._lidar_metadata, topics,
                                    self._video_time_base())
            wanted = None if bag.is_salvage else [t for t, m in topics.items() if self.planner.route(t, m)]
            try:
                for msg in bag.messages(wanted, raw=True):
                    dispatcher.feed(msg.topic, msg.msgtype, msg.log_time_ns, msg.data, bag.deserialize)
            except BagTruncatedError as err:
                self.qa["truncation"] = {"file": err.path, "offset": err.offset, "messages_read": err.messages_read,
                                         "lost": err.lost}
                self._damage(f"bag truncated: {err}")
            if bag.schema_conflicts:
                self.qa["schema_conflicts"] = bag.schema_conflicts
                for msgtype, diffs in bag.schema_conflicts.items():
                    self.shards.warn(f"the bag's definition of {msgtype} differs from ours (the bag's is used): "
                                     + "; ".join(diffs))
        listed = self.qa["input"].get("topics", {})
        unknown = {t: dict(listed[t]) for t, m in topics.items() if not self.planner.route(t, m)}
        self.qa["unknown_topics"] = dict(sorted((unknown | dispatcher.unknown).items()))
        self._check_rig(dispatcher.topics)
        for line in dispatcher.warnings:
            self._damage(line)
        for stream, error in dispatcher.failed.items():
            self._damage(f"{stream}: decoding stopped: {error}")
        self.reports = dispatcher.finish()
        self.routes = dispatcher.routes

    def decode_pcap(self, path: Path) -> None:
        """LiDAR only: every UDP datagram of an Ouster pcap, in file order, capture time as record time."""
        self.qa["input"] = _input_summary(path)
        lidars = [n for n, s in self.rig.rig.sensors.items() if s.kind == "ouster_lidar"] if self.rig else []
        spec = self.rig.rig.sensors[lidars[0]] if lidars and self.rig is not None else None
        stream = lidars[0] if lidars else "lidar"
        topic = f"pcap:{path.name}"
        route = Route(topic, "ouster/pcap", "lidar_packets", stream, "scans", stream if spec else None, spec)
        found = self._lidar_metadata(route, pcap=path)
        assert found is not None  # metadata_beside raises when there is none
        lidar = LidarStream(self.shards, stream, found[0], found[1])
        lidar.topic_log(topic, route.msgtype)
        cfg = lidar.decoder.info.config
        ports = [p if p else None for p in (cfg.udp_port_lidar, cfg.udp_port_imu)]
        for index, (t_ns, _port, payload) in enumerate(read_pcap_packets(path, ports[0], ports[1])):
            lidar.add_packet(topic, index, t_ns, np.frombuffer(payload, dtype=np.uint8))
        self.reports = {stream: lidar.finish()}
        self.routes = {stream: [route]}

    # -------------------------------------------------------------------------------------------- manifest
    def _damage(self, line: str) -> None:
        self.damage.append(line)
        self.shards.warn(line)

    def _check_rig(self, seen: dict[str, str]) -> None:
        """Warn for rig topics absent from the bag and rig topics whose type differs from the bag's."""
        if self.rig is None:
            return
        missing = []
        for name, spec in self.rig.rig.sensors.items():
            for topic in (spec.topic, *spec.extra_topics.values()):
                if topic not in seen:
                    missing.append(topic)
                    self._damage(f"rig sensor {name!r}: topic {topic} is not in the bag")
            if spec.topic in seen and seen[spec.topic] != spec.msgtype:
                self._damage(f"rig sensor {name!r}: topic {spec.topic} has type {seen[spec.topic]} in the bag, "
                             f"the rig says {spec.msgtype} (decoded as the bag's type)")
        self.qa["missing_rig_topics"] = missing

    def write_manifest(self) -> None:
        """Counts and info of every stream; damage warnings per stream; the qa section."""
        for stream, report in sorted(self.reports.items()):
            routes = self.routes[stream]
            main = next((r for r in routes if r.spec is None or r.topic == r.spec.topic), routes[0])
            topics = report.info.get("topics", {})
            info = dict(report.info)
            info.update(_stream_summary(main, topics))
            for key, n in sorted(report.counts.items()):
                self.shards.count(stream, key, n)
            self.shards.set_info(stream, **info)
            for line in _stream_damage(stream, report):
                self._damage(line)
        self.qa["input_damage"] = list(self.damage)
        self.shards.qa.update(self.qa)


def _stream_summary(main: Route, topics: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Stream-level type, sensor, role, time range, rate and gaps (of the main topic)."""
    firsts = [t["log_time_ns"][0] for t in topics.values() if t["log_time_ns"][0] is not None]
    lasts = [t["log_time_ns"][1] for t in topics.values() if t["log_time_ns"][1] is not None]
    main_info = topics.get(main.topic, {})
    return {
        "type": main.stream_type,
        "sensor": main.sensor,
        "role": main.spec.role if main.spec is not None else None,
        "main_topic": main.topic,
        "log_time_ns": [min(firsts), max(lasts)] if firsts else [None, None],
        "rate_hz": main_info.get("rate_hz"),
        "gaps": main_info.get("gaps"),
    }


def _stream_damage(stream: str, report: StreamReport) -> list[str]:
    """One line per kind of input damage a stream report shows."""
    lines = []
    for topic, t in report.info.get("topics", {}).items():
        for reason, entry in t["skipped"].items():
            lines.append(f"{stream}: {entry['count']} message(s) of {topic} skipped ({reason}); first indices "
                         f"{entry['indices'][:10]}")
        gaps = t.get("gaps")
        if gaps and gaps["missing"]:
            lines.append(f"{stream}: {topic} has {gaps['gaps']} gap(s), {gaps['missing']} message(s) missing")
    quarantine = report.info.get("quarantine")
    if quarantine and (quarantine["cd_events"] or quarantine["triggers"]):
        lines.append(f"{stream}: {quarantine['cd_events']} CD events and {quarantine['triggers']} triggers "
                     f"quarantined ({quarantine['by_reason']}), sensor time range {quarantine['t_us_range']}")
    decoder = report.info.get("decoder")
    if decoder and decoder["dropped_packets"]:
        lines.append(f"{stream}: {decoder['dropped_packets']} LiDAR packet(s) missing inside the stream; "
                     f"incomplete frames {decoder['incomplete_frame_ids'][:10]}")
    if decoder and decoder["init_id_mismatch_packets"]:
        lines.append(f"{stream}: {decoder['init_id_mismatch_packets']} LiDAR packet(s) with another init_id "
                     f"(first at {decoder['init_id_mismatch_first_index']}) skipped")
    return lines
