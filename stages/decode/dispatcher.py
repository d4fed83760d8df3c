"""One pass over a bag's messages: each message is deserialised once and handed to its stream writers.

`TopicRouter` (`router`) says which stream and table a topic goes to; the `Dispatcher` creates the writer for it
(`writers`) and feeds it. Per topic, messages pass through a `ReorderBuffer` keyed by the first writer's
`order_key`, so writers see them in sensor order even where the bag recorded them slightly out of order.

Writers are created on a topic's first message (so a damaged bag read sequentially, whose topics are not known
in advance, works the same way). A message that cannot be deserialised is counted as skipped by its writers
with the error; a writer that raises an `OctoError` is marked failed (a manifest warning) and the rest of its
topic is counted as skipped. Topics of unknown types are counted and never deserialised.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

from pipeline.errors import OctoError
from pipeline.rig_bundle import RigBundle
from pipeline.shards import ShardWriter
from stages.decode.codecs.can import DbcWarning, load_dbc_lenient
from stages.decode.codecs.ouster import OusterMetadataError
from stages.decode.params import DecodeParams
from stages.decode.reorder import ReorderBuffer
from stages.decode.router import Route, TopicRouter
from stages.decode.writers.can import CanStream
from stages.decode.writers.events import EventCameraStream
from stages.decode.writers.lidar import LidarStream
from stages.decode.writers.protocol import SkippedStream, StreamHandler, StreamReport
from stages.decode.writers.tables import TABLE_KINDS, TableStream
from stages.decode.writers.video import VideoStream

log = logging.getLogger(__name__)

# Ouster metadata of a LiDAR route: (JSON text, where it came from), or None when there is none.
MetadataLookup = Callable[[Route], tuple[str, str] | None]
Deserialize = Callable[[bytes, str], Any]


@dataclass
class PassResult:
    """What a pass over (some of) a bag's topics found: stream -> report and routes, every topic seen (topic ->
    msgtype), topics of unknown types (topic -> {msgtype, messages}), writer-creation warnings (sorted) and
    streams that failed (stream -> error, sorted by stream)."""

    reports: dict[str, StreamReport] = field(default_factory=dict)
    routes: dict[str, list[Route]] = field(default_factory=dict)
    topics: dict[str, str] = field(default_factory=dict)
    unknown: dict[str, dict[str, Any]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)

    @staticmethod
    def merge(parts: Iterable[PassResult]) -> PassResult:
        """The results of passes over disjoint sets of streams as one (warnings sorted: a fixed order whatever
        the split)."""
        out = PassResult()
        for part in parts:
            out.reports |= part.reports
            out.routes |= part.routes
            out.topics |= part.topics
            out.unknown |= part.unknown
            out.warnings += part.warnings
            out.failed |= part.failed
        out.warnings.sort()
        out.failed = dict(sorted(out.failed.items()))
        return out


class Dispatcher:
    """Routes messages to stream writers (see the module docstring).

    `topics` (topic -> msgtype) lists the bag's topics when known in advance; it grows as topics are seen.
    `video_time_base`: the MP4 time base of remuxed video (its timestamps are synthetic frame numbers).
    `params`: the stage's parameters, handed to every writer and reorder buffer.
    """

    def __init__(self, shards: ShardWriter, params: DecodeParams, router: TopicRouter, rig: RigBundle | None,
                 lidar_metadata: MetadataLookup, topics: dict[str, str], video_time_base: Fraction) -> None:
        self.shards = shards
        self.params = params
        self.router = router
        self.rig = rig
        self.lidar_metadata = lidar_metadata
        self.topics = dict(topics)
        self.video_time_base = video_time_base
        self.routes: dict[str, list[Route]] = {}  # stream -> routes
        self.unknown: dict[str, dict[str, Any]] = {}  # topic -> {msgtype, messages}
        self.failed: dict[str, str] = {}  # stream -> error
        self.warnings: list[str] = []  # writer-creation problems (e.g. a DBC that cannot be loaded)
        self._handlers: dict[str, list[StreamHandler]] = {}  # topic -> writers
        self._by_key: dict[tuple[str, str], StreamHandler] = {}  # (stream, writer key) -> writer
        self._index: dict[str, int] = {}
        self._reorder: dict[str, ReorderBuffer] = {}

    # ------------------------------------------------------------------------------------------ the pass
    def feed(self, topic: str, msgtype: str, log_time_ns: int, data: bytes, deserialize: Deserialize) -> None:
        """Deserialise one raw message (when some writer wants it) and hand it to its writers."""
        handlers = self._handlers.get(topic)
        if handlers is None:
            handlers = self._create(topic, msgtype)
        if not handlers:
            entry = self.unknown.setdefault(topic, {"msgtype": msgtype, "messages": 0})
            entry["messages"] += 1
            return
        index = self._index[topic]
        self._index[topic] = index + 1
        try:
            msg = deserialize(data, msgtype)
        except Exception as err:  # rosbags raises struct/index/value errors on damaged CDR: skip, count
            detail = f"{type(err).__name__}: {err}"
            for handler in handlers:
                handler.skip(topic, index, log_time_ns, "undecodable", detail)
            return
        try:
            key = handlers[0].order_key(topic, msg)
        except (AttributeError, TypeError, ValueError):  # a message without its order field keeps its place
            key = None
        for item in self._reorder[topic].push(key, log_time_ns, (index, log_time_ns, msg)):
            self._deliver(topic, handlers, *item)

    def _deliver(self, topic: str, handlers: list[StreamHandler], index: int, log_time_ns: int, msg: Any) -> None:
        for handler in handlers:
            if handler.stream in self.failed:
                handler.skip(topic, index, log_time_ns, "stream_failed", self.failed[handler.stream])
                continue
            try:
                handler.add(topic, index, log_time_ns, msg)
            except OctoError as err:
                log.warning("%s: stopped decoding at message %d of %s: %s", handler.stream, index, topic, err)
                self.failed[handler.stream] = str(err)
                handler.skip(topic, index, log_time_ns, "stream_failed", str(err))

    def finish(self) -> PassResult:
        """Release held messages, finish every writer; the pass's result (a stream's report sums the counts of
        its writers)."""
        for topic, buffer in self._reorder.items():
            for item in buffer.drain():
                self._deliver(topic, self._handlers[topic], *item)
        reports: dict[str, StreamReport] = {}
        for (stream, _), handler in self._by_key.items():
            part = handler.finish()
            merged = reports.setdefault(stream, StreamReport())
            for key, n in part.counts.items():
                merged.counts[key] = merged.counts.get(key, 0) + n
            topics = merged.info.setdefault("topics", {})
            for topic, entry in part.info.get("topics", {}).items():
                held = self._reorder.get(topic)
                topics[topic] = entry | {"reordered": held.reordered if held else 0, "late": held.late if held else 0}
            merged.info.update({k: v for k, v in part.info.items() if k != "topics"})
        return PassResult(reports, self.routes, self.topics, self.unknown, sorted(self.warnings),
                          dict(sorted(self.failed.items())))  # the order PassResult.merge gives

    # ------------------------------------------------------------------------------------------ writers
    def _create(self, topic: str, msgtype: str) -> list[StreamHandler]:
        self.topics.setdefault(topic, msgtype)
        route = self.router.route(topic, msgtype)
        handlers: list[StreamHandler] = []
        if route is not None:
            self.routes.setdefault(route.stream, []).append(route)
            self._index[topic] = 0
            self._reorder[topic] = ReorderBuffer(self.params.reorder_window_ns, self.params.reorder_max_messages)
            handlers.append(self._writer(route))
            if route.kind == "image_meta":
                handlers += [h for (_, key), h in self._by_key.items()
                             if key == "video" and isinstance(h, VideoStream) and h.meta_topic == topic]
        self._handlers[topic] = handlers
        return handlers

    def _writer(self, route: Route) -> StreamHandler:
        if route.kind in TABLE_KINDS:
            key = f"table:{route.table}"
            if (route.stream, key) not in self._by_key:
                self._by_key[(route.stream, key)] = TableStream(self.shards, self.params, route.stream, route.table,
                                                                route.topic, route.msgtype, route.kind)
            return self._by_key[(route.stream, key)]
        if route.kind == "lidar_packets":
            return self._lidar(route)
        key = {"events": f"events:{route.topic}", "video": "video", "can": f"can:{route.topic}"}[route.kind]
        if (route.stream, key) not in self._by_key:
            self._by_key[(route.stream, key)] = self._new_writer(route)
        return self._by_key[(route.stream, key)]

    def _new_writer(self, route: Route) -> StreamHandler:
        spec = route.spec
        if route.kind == "events":
            cam = spec.camera if spec is not None else None
            return EventCameraStream(self.shards, self.params, route.stream, route.topic, route.msgtype,
                                     cam.width if cam else None, cam.height if cam else None)
        if route.kind == "video":
            meta = self.router.meta_partner(route, self.topics)
            video = VideoStream(self.shards, self.params, route.stream, route.topic, route.msgtype, meta,
                                self.video_time_base)
            if meta is not None and meta in self._handlers:
                self._handlers[meta].append(video)
            return video
        db, dbc_name = None, None
        warnings: list[DbcWarning] = []
        if spec is not None and spec.dbc and self.rig is not None:
            dbc_name = spec.dbc
            try:
                db, warnings = load_dbc_lenient(self.rig.file(spec.dbc))
            except OctoError as err:  # DbcLoadError, or the rig naming a file it lacks
                self.warnings.append(f"{route.stream}: DBC {spec.dbc} not usable ({err}); raw CAN frames only")
        return CanStream(self.shards, self.params, route.stream, route.topic, route.msgtype, db, dbc_name, warnings)

    def _lidar(self, route: Route) -> StreamHandler:
        key = (route.stream, "lidar")
        handler = self._by_key.get(key)
        if handler is None:
            found = self.lidar_metadata(route)
            if found is None:
                handler = SkippedStream(route.stream, "no_metadata", "no Ouster metadata JSON: the bag has no "
                                        "`*/metadata` String topic; pass --metadata with the sensor's metadata JSON "
                                        "(or --rig whose LiDAR sensor names one)", self.params)
            else:
                try:
                    handler = LidarStream(self.shards, self.params, route.stream, found[0], found[1])
                except OusterMetadataError as err:
                    handler = SkippedStream(route.stream, "bad_metadata", str(err), self.params)
            if isinstance(handler, SkippedStream):
                self.warnings.append(f"{route.stream}: LiDAR packets not decoded ({handler.detail})")
            self._by_key[key] = handler
        assert isinstance(handler, LidarStream | SkippedStream)
        handler.topic_log(route.topic, route.msgtype)
        return handler
