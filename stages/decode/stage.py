"""`octo decode`: one indexed pass from a rig recording to raw shards in device clocks.

Input: a rosbag2 directory (mcap or sqlite3), a bare `.mcap`, a ROS 1 `.bag`, or an Ouster `.pcap` (LiDAR
only; its metadata JSON defaults to the `.json` with the pcap's stem beside it). The bag is read once, over
every topic of a known type, in record order, and each message is dispatched by topic to its stream writer
(`stages.decode.router` says which, `stages.decode.dispatcher` feeds it; the writers are in
`stages.decode.writers`); an indexed bag's streams are split over forked processes, each reading only its own
topics (`stages.decode.parallel`, `OCTO_DECODE_PROCESSES`). Output: one shard directory, `<out>/<stream>/...`,
and `<out>/_manifest.json` listing every stream with its type, sensor and role, counts, time range, rate, gaps
and skipped messages; `qa` holds the input summary (topics, unknown types, truncation, missing rig topics) and
`qa.input_damage` the problems found.

Policy on bad input (nothing crashes, nothing disappears silently):

- a truncated/corrupt MCAP, ROS 1 bag or sqlite3 file: everything readable is decoded; the truncation (byte
  offset, messages read) is recorded; an empty (0-byte) bag or pcap is recorded as "empty"; a pcap cut inside a
  record, snap-length cuts and lost IPv4 fragments are recorded with counts;
- a topic whose schema cannot be parsed or whose message encoding is not CDR (`qa.unsupported_topics`), event
  packets of another encoding than EVT3 (counted per encoding), a bag with no decodable stream, an Ouster stream
  whose packets all fail (wrong metadata, serial or init id: no scan) are input damage with counts;
- a malformed message (undeserialisable, wrong packet size, odd EVT3 byte count, undecodable HEVC packet) is
  skipped and counted with its topic and index; corrupt EVT3 time spans are quarantined (`<stream>/quarantine/`);
- a sensor of the rig whose topic is absent from the bag, and a rig topic whose type differs, are warnings;
- topics of unknown types are listed (`qa.unknown_topics`) and skipped.

Every such problem is a manifest warning and an entry of `qa.input_damage`; `run` returns 0 unless
`params.strict` is set and input damage was found (then 1). Errors that leave nothing to decode (no such bag, a rig
bundle that does not parse, an unreadable pcap) raise `OctoError`.
"""

from __future__ import annotations

import dataclasses
import logging
from contextlib import closing, nullcontext
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.bags import BagEmptyError, BagReader
from pipeline.config import to_jsonable
from pipeline.errors import BagTruncatedError, ConfigError
from pipeline.gc_freeze import existing_objects_frozen
from pipeline.malloc_tuning import keep_freed_memory
from pipeline.progress import progress
from pipeline.rig_bundle import RigBundle, load_rig
from pipeline.shards import ShardWriter
from pipeline.shared_chunks import SharedChunks
from pipeline.stage_contract import StageInputs
from stages.decode import STAGE
from stages.decode.codecs.ouster_pcap import PcapReadReport, metadata_beside, read_pcap_packets
from stages.decode.dispatcher import Dispatcher, PassResult
from stages.decode.parallel import TopicLoad, decode_processes, partition, run_passes
from stages.decode.params import DecodeParams
from stages.decode.router import KIND_BY_MSGTYPE, Route, TopicRouter
from stages.decode.writers.lidar import LidarStream
from stages.decode.writers.protocol import StreamReport

log = logging.getLogger(__name__)

METADATA_MSGTYPE = "std_msgs/msg/String"  # ouster-ros publishes the sensor metadata JSON as a String


def run(params: DecodeParams, inputs: StageInputs, out: Path) -> int:
    """Decode `inputs["bag"]` (bag or pcap) into the shard directory `out`; returns the exit status (see the
    module docstring).

    `inputs["rig"]`: rig bundle directory (stream names, roles, camera sizes, Ouster metadata, DBC), or None.
    `inputs["metadata"]`: Ouster metadata JSON overriding the rig's (and the pcap's neighbour), or None.
    """
    metadata = inputs.get("metadata")
    metadata_path = None if metadata is None else Path(metadata)
    if metadata_path is not None and not metadata_path.is_file():
        raise ConfigError(f"--metadata {metadata_path}: no such file; pass the Ouster sensor's metadata JSON")
    STAGE.check_inputs(inputs)  # --bag given, and every path given exists
    keep_freed_memory()  # megabyte buffers come and go many times a second (pipeline/malloc_tuning.py)
    bag_in, rig_dir = inputs["bag"], inputs.get("rig")
    assert bag_in is not None  # check_inputs refuses a missing required input
    bag, out = Path(bag_in), Path(out)
    rig = load_rig(Path(rig_dir)) if rig_dir is not None else None
    manifest_params = to_jsonable(params) | {
        "bag": str(bag),
        "rig": None if rig_dir is None else str(rig_dir),
        "metadata": None if metadata_path is None else str(metadata_path),
    }
    hashed: dict[str, Path] = {}  # the bag itself is fingerprinted by name and size in qa.input, not hashed
    if rig_dir is not None:
        hashed["rig"] = Path(rig_dir)
    if metadata_path is not None:
        hashed["metadata"] = metadata_path
    with ShardWriter(out, STAGE.name, manifest_params, hashed, rows_per_part=params.rows_per_part) as shards:
        session = _Session(shards, params, rig, metadata_path)
        if bag.suffix == ".pcap":
            session.decode_pcap(bag)
        else:
            session.decode_bag(bag)
        session.write_manifest()
        damage = list(session.damage)
    for line in damage:
        log.warning("%s: %s", bag, line)
    return 1 if params.strict and damage else 0


def _input_summary(path: Path) -> dict[str, Any]:
    """Path, format and byte size of the input (a fingerprint without reading the data twice)."""
    files = sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]
    fmt = "pcap" if path.suffix == ".pcap" else "ros1_bag" if path.suffix == ".bag" else (
        "mcap" if path.suffix == ".mcap" else "rosbag2")
    return {"path": str(path), "format": fmt, "files": {p.name: p.stat().st_size for p in files}}


class _Session:
    """One decode run: the pass over the input, then the manifest."""

    def __init__(self, shards: ShardWriter, params: DecodeParams, rig: RigBundle | None,
                 metadata_json: Path | None) -> None:
        self.shards = shards
        self.params = params
        self.rig = rig
        self.metadata_json = metadata_json
        self.router = TopicRouter(rig)
        self.damage: list[str] = []
        self.qa: dict[str, Any] = {}
        self.reports: dict[str, StreamReport] = {}
        self.routes: dict[str, list[Route]] = {}
        self._bag_metadata: dict[str, str] = {}  # String topic -> JSON text (ouster-ros /metadata)

    # -------------------------------------------------------------------------------------------- inputs
    def _video_time_base(self) -> Fraction:
        hz = self.rig.rig.pps.trigger_hz if self.rig is not None else self.params.default_video_rate_hz
        return Fraction(1, int(hz))

    def _lidar_metadata(self, route: Route, pcap: Path | None = None) -> tuple[str, str] | None:
        """(JSON text, source) for a LiDAR route: `--metadata` (an explicit override), else the bag's own metadata
        topic (what the driver published for this very recording), else the rig's file, else the pcap's
        neighbour; None when there is none (the stream is then reported as not decoded)."""
        bag_topic = self._bag_metadata_topic(route) if pcap is None else None
        if self.metadata_json is not None:
            text = self.metadata_json.read_text()
            if bag_topic is not None and self._bag_metadata[bag_topic].strip() != text.strip():
                self.shards.warn(f"{route.stream}: --metadata {self.metadata_json} used, although the bag's own "
                                 f"metadata topic {bag_topic} differs from it")
            return text, str(self.metadata_json)
        if bag_topic is not None:
            return self._bag_metadata[bag_topic], f"bag topic {bag_topic}"
        if route.spec is not None and route.spec.metadata and self.rig is not None:
            path = self.rig.file(route.spec.metadata)
            return path.read_text(), str(path)
        if pcap is not None:
            path = metadata_beside(pcap)
            return path.read_text(), str(path)
        return None

    def _bag_metadata_topic(self, route: Route) -> str | None:
        """The bag's metadata topic for a LiDAR route: the one in its namespace, else the first."""
        if not self._bag_metadata:
            return None
        namespace = route.topic.rsplit("/", 1)[0] + "/"
        return next((t for t in sorted(self._bag_metadata) if t.startswith(namespace)), min(self._bag_metadata))

    def _read_bag_metadata(self, bag: BagReader, topics: dict[str, str]) -> None:
        """First message of each String topic named `*/metadata`, when the bag has LiDAR packets."""
        if not any(KIND_BY_MSGTYPE.get(m) == "lidar_packets" for m in topics.values()):
            return
        wanted = [t for t, m in topics.items() if m == METADATA_MSGTYPE and t.endswith("metadata")]
        for topic in wanted:
            for msg in bag.messages([topic], raw=False):
                self._bag_metadata[topic] = str(msg.data.data)
                break

    # -------------------------------------------------------------------------------------------- passes
    def decode_bag(self, path: Path) -> None:
        """The one pass over a bag (indexed; sequential salvage for a damaged MCAP, ROS 1 bag or sqlite3 file)."""
        self.qa["input"] = _input_summary(path)
        try:
            BagReader(path).check_not_empty()
        except BagEmptyError as err:
            self.qa["input"]["empty"] = True
            self._damage(str(err))
            return
        with BagReader(path) as bag:
            topics: dict[str, str] = {}
            self.qa["input"]["read"] = "sequential salvage (damaged bag)" if bag.is_salvage else "indexed"
            if not bag.is_salvage:
                summary = bag.topics
                topics = {t: s.msgtype for t, s in summary.items()}
                self.qa["input"]["topics"] = {t: {"msgtype": s.msgtype, "messages": s.count}
                                              for t, s in summary.items()}
                self._read_bag_metadata(bag, topics)
            wanted = None if bag.is_salvage else [t for t, m in topics.items() if self.router.route(t, m)]
            if wanted is None:
                result = self._pass(bag, None, topics)
            else:
                counts = self.qa["input"]["topics"]
                loads = [TopicLoad(route, counts[t]["messages"]) for t in wanted
                         if (route := self.router.route(t, topics[t])) is not None]
                groups = partition(loads, decode_processes())
                warned = len(self.shards.warnings)
                if len(groups) > 1:
                    share = bag.share_chunks(groups)
                    try:
                        result = run_passes(
                            groups, lambda group, _: self._pass(bag, group, topics, share=share),
                            lambda group, number: self._pass_in_child(path, bag, group, topics, number, share),
                            self.shards)
                    finally:
                        if share is not None:
                            share.close()
                else:
                    result = self._pass(bag, wanted, topics)
                self.shards.warnings[warned:] = sorted(self.shards.warnings[warned:])  # whatever the split
            unsupported = bag.unsupported
            if unsupported:
                self.qa["unsupported_topics"] = {}
                for topic, reason in sorted(unsupported.items()):
                    count = self.qa["input"].get("topics", {}).get(topic, {}).get("messages")
                    self.qa["unsupported_topics"][topic] = {"reason": reason, "messages": count}
                    n = "its messages" if count is None else f"its {count} message(s)"
                    self._damage(f"topic {topic}: not decodable ({reason}); {n} skipped")
            if bag.schema_conflicts:
                self.qa["schema_conflicts"] = bag.schema_conflicts
                for msgtype, diffs in bag.schema_conflicts.items():
                    self.shards.warn(f"the bag's definition of {msgtype} differs from ours (the bag's is used): "
                                     + "; ".join(diffs))
        listed = self.qa["input"].get("topics", {})
        unknown = {t: dict(listed[t]) for t, m in topics.items()
                   if not self.router.route(t, m) and t not in self.qa.get("unsupported_topics", {})}
        self.qa["unknown_topics"] = dict(sorted((unknown | result.unknown).items()))
        self._check_rig(result.topics)
        for line in result.warnings:
            self._damage(line)
        for stream, error in result.failed.items():
            self._damage(f"{stream}: decoding stopped: {error}")
        self.reports = result.reports
        self.routes = result.routes
        not_decoded = {t: e for t, e in self.qa["unknown_topics"].items() if t not in self._bag_metadata}
        if not_decoded:  # (an Ouster metadata topic was read for its JSON)
            self.shards.warn("topics of types decode does not know, not decoded: " + ", ".join(
                f"{t} ({e['msgtype']}, {e['messages']} messages)" for t, e in not_decoded.items()))
        if not self.reports:
            seen = ", ".join(f"{t} ({m})" for t, m in sorted(result.topics.items())) or "none"
            self._damage(f"{path}: no decodable stream in the bag (topics: {seen})")

    def _pass(self, bag: BagReader, wanted: list[str] | None, topics: dict[str, str], bar_line: int = 0,
              share: SharedChunks | None = None) -> PassResult:
        """One pass over the `wanted` topics of an open bag (all when None: a damaged bag read sequentially); its
        progress bar (on a terminal) on line `bar_line`, one per process; `share`: the decompressed chunks shared
        by the decode processes, this one being number `bar_line`."""
        dispatcher = Dispatcher(self.shards, self.params, self.router, self.rig, self._lidar_metadata, topics,
                                self._video_time_base())
        total = None if wanted is None else sum(self.qa["input"]["topics"][t]["messages"] for t in wanted)
        shared = None if share is None else share.reader(bar_line)
        with existing_objects_frozen(), shared or nullcontext():  # the share is left whatever happens
            try:
                with closing(bag.messages(wanted, raw=True, shared=shared)) as messages:
                    for msg in progress(messages, total=total, desc=f"decode {bag.path.name}", unit="msg",
                                        position=bar_line):
                        dispatcher.feed(msg.topic, msg.msgtype, msg.log_time_ns, msg.data, bag.deserialize)
            except BagTruncatedError as err:
                self.qa["truncation"] = {"file": err.path, "offset": err.offset, "messages_read": err.messages_read,
                                         "lost": err.lost}
                self._damage(f"bag truncated: {err}")
            return dispatcher.finish()

    def _pass_in_child(self, path: Path, bag: BagReader, wanted: list[str], topics: dict[str, str], number: int,
                       share: SharedChunks | None) -> PassResult:
        """`_pass` over `wanted` in forked child `number`: with the parent's open bag when a child may read it
        (`BagReader.fork_safe`), else with the bag opened anew."""
        if bag.fork_safe:
            return self._pass(bag, wanted, topics, bar_line=number, share=share)
        with BagReader(path) as own:
            return self._pass(own, wanted, topics, bar_line=number)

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
        lidar = LidarStream(self.shards, self.params, stream, found[0], found[1])
        lidar.topic_log(topic, route.msgtype)
        cfg = lidar.decoder.info.config
        ports = [p if p else None for p in (cfg.udp_port_lidar, cfg.udp_port_imu)]
        report = PcapReadReport()
        packets = read_pcap_packets(path, ports[0], ports[1], self.params.pcap_fragment_timeout_ns,
                                    self.params.pcap_max_pending_datagrams, report=report)
        for index, (t_ns, _port, payload) in enumerate(progress(packets, desc=f"decode {path.name}", unit="pkt")):
            lidar.add_packet(topic, index, t_ns, np.frombuffer(payload, dtype=np.uint8))
        self.qa["pcap"] = dataclasses.asdict(report) | {"empty": report.empty}
        for line in report.damage():
            self._damage(line)
        if not report.empty and report.records and not report.datagrams:
            self._damage(f"{path}: {report.records} record(s) but no UDP datagram to the metadata's ports "
                         f"{[p for p in ports if p]} ({report.other_ports} to other ports, {report.not_udp_ipv4} "
                         "not UDP/IPv4); check --metadata")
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
    lines += _lidar_damage(stream, report.info)
    return lines


def _lidar_damage(stream: str, info: dict[str, Any]) -> list[str]:
    """The damage lines of an Ouster stream (from its decoder stats): every packet not in a scan is named."""
    d = info.get("decoder")
    if d is None:
        return []
    lines = []
    verb = "decoded anyway (soft_id_check)" if d["mismatched_packets_decoded"] else "skipped"
    if d["dropped_packets"]:
        lines.append(f"{stream}: {d['dropped_packets']} LiDAR packet(s) missing inside the stream; "
                     f"incomplete frames {d['incomplete_frame_ids'][:10]}")
    if d["init_id_mismatch_packets"]:
        seen = sorted(d["init_id_mismatch_values"])[:5]
        lines.append(f"{stream}: {d['init_id_mismatch_packets']} LiDAR packet(s) with init_id {seen}, the metadata "
                     f"says {info.get('init_id')} (first at {d['init_id_mismatch_first_index']}): {verb}")
    if d["prod_sn_mismatch_packets"]:
        lines.append(f"{stream}: {d['prod_sn_mismatch_packets']} LiDAR packet(s) with another serial than the "
                     f"metadata's {info.get('serial')} (first at {d['prod_sn_mismatch_first_index']}): {verb}")
    if d["late_packets"]:
        lines.append(f"{stream}: {d['late_packets']} LiDAR packet(s) of an already written frame dropped (late)")
    if d["frame_id_restarts"]:
        lines.append(f"{stream}: the LiDAR frame id went backwards {d['frame_id_restarts']} time(s) (sensor "
                     "restart or concatenated recordings)")
    if d["imu_packets_not_decoded"]:
        lines.append(f"{stream}: {d['imu_packets_not_decoded']} Ouster IMU packet(s) counted, not decoded "
                     "(IMU profile other than LEGACY)")
    if not d["packets"]:
        lines.append(f"{stream}: no LiDAR packet in the input")
    elif not d["scans"] and d["packets"] > d["imu_packets"]:
        sizes = dict(list(d["malformed_sizes"].items())[:5])
        lines.append(f"{stream}: {d['packets']} packet(s) but no LiDAR scan decoded (profile "
                     f"{info.get('udp_profile_lidar')}: {d['lidar_packets']} lidar packets accepted, "
                     f"{d['malformed_packets']} of another size {sizes}, {d['init_id_mismatch_packets']} init_id and "
                     f"{d['prod_sn_mismatch_packets']} serial mismatches); check that the metadata JSON belongs to "
                     "this recording")
    return lines
