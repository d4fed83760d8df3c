"""Bag access without ROS: rosbag2 directories (MCAP or sqlite3), bare `.mcap` files and ROS 1 `.bag` files.

Reading goes through rosbags' `AnyReader` (indexed, time-ordered, only the chosen topics are read). A damaged
MCAP (no valid footer or summary, e.g. a recording cut short) cannot be opened that way; it is then read
sequentially with the `mcap` stream reader: every message in the readable chunks is delivered, in file order
(which is record order for a recorder), and then `BagTruncatedError` names the file, the byte offset of the
first unreadable record and how many messages were read.

Type definitions embedded in a bag take precedence over ours (`schemas/msg`); where they differ from ours the
differences are listed in `BagReader.schema_conflicts` (and logged) so that a stage can report them.

Writing (`BagWriter`) produces a rosbag2 directory (metadata.yaml + one `.mcap`) with zstd-compressed chunks and
our custom types, deterministically: the same messages give the same bytes.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from pipeline.errors import BagError, BagTruncatedError
from schemas.messages import compare_definitions, rig_typestore

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag, from its index: message type and message count."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class TopicStats:
    """One topic measured by a pass over the bag: count, serialized bytes, first/last record time (int64 ns)."""

    name: str
    msgtype: str
    count: int
    bytes: int
    first_ns: int
    last_ns: int


@dataclass(frozen=True)
class BagMessage:
    """One message: topic, type, bag record time (int64 ns) and either raw CDR/ROS 1 bytes or a message."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: Any


def _storage_files(path: Path) -> list[Path]:
    """The storage files of a rosbag2 directory, from its metadata.yaml."""
    meta_path = path / "metadata.yaml"
    if not meta_path.is_file():
        raise BagError(
            f"{path}: a rosbag2 directory needs a metadata.yaml; none found. Pass the bag directory."
        )
    info = yaml.safe_load(meta_path.read_text())["rosbag2_bagfile_information"]
    return [path / rel for rel in info.get("relative_file_paths", [])]


class _McapSalvage:
    """Sequential reader of a damaged MCAP file: yields messages until the first unreadable record."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.typestore = get_typestore(Stores.EMPTY)

    def _register(self, channel: Channel) -> None:
        schema = self.schemas.get(channel.schema_id)
        if (
            schema is not None
            and schema.encoding == "ros2msg"
            and schema.name not in self.typestore.fielddefs
        ):
            self.typestore.register(get_types_from_msg(schema.data.decode(), schema.name))

    def messages(self) -> Iterator[tuple[Channel, Message]]:
        """Yield (channel, message) in file order, then raise BagTruncatedError at the damage (if any)."""
        count = 0
        with self.path.open("rb") as stream:
            good_offset = 0
            try:
                for record in StreamReader(stream, skip_magic=False).records:
                    if isinstance(record, Schema):
                        self.schemas[record.id] = record
                    elif isinstance(record, Channel):
                        self.channels[record.id] = record
                        self._register(record)
                    elif isinstance(record, Message):
                        count += 1
                        yield self.channels[record.channel_id], record
                    good_offset = stream.tell()
            except (McapError, EOFError, ValueError, KeyError) as err:
                raise BagTruncatedError(
                    str(self.path),
                    good_offset,
                    count,
                    f"the record starting there cannot be read ({type(err).__name__}: {err}); "
                    "every message from there to the end of the file is lost",
                ) from None
        raise BagTruncatedError(
            str(self.path),
            good_offset,
            count,
            "the file has no valid footer/summary section (recording cut short)",
        )


class BagReader:
    """Read a recording: rosbag2 directory (mcap or sqlite3 storage), bare `.mcap`, or ROS 1 `.bag`.

    Use as a context manager. `topics` lists what the bag holds; `messages()` iterates chosen topics.
    """

    def __init__(self, path: str | Path, typestore: Typestore | None = None) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(
                f"{self.path}: no such file or directory. Pass a rosbag2 directory, .mcap or .bag."
            )
        if self.path.is_file() and self.path.suffix not in (".mcap", ".bag"):
            raise BagError(
                f"{self.path}: unsupported bag file type {self.path.suffix!r}. Pass a rosbag2 directory "
                "(with metadata.yaml), a .mcap file or a ROS 1 .bag file."
            )
        self.default_typestore = typestore or rig_typestore()
        self._reader: AnyReader | None = None
        self._salvage: _McapSalvage | None = None
        self.schema_conflicts: dict[str, list[str]] = {}

    # -- opening -------------------------------------------------------------------------------------------
    def __enter__(self) -> BagReader:
        self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _mcap_files(self) -> list[Path]:
        if self.path.is_file():
            return [self.path] if self.path.suffix == ".mcap" else []
        return [p for p in _storage_files(self.path) if p.suffix == ".mcap"]

    def open(self) -> None:
        """Open the bag; a damaged MCAP switches to sequential salvage reading (see module docstring)."""
        if self.path.is_dir():
            _storage_files(self.path)  # a clear error when metadata.yaml is missing
        try:
            reader = AnyReader([self.path], default_typestore=self.default_typestore)
            reader.open()
        except AnyReaderError as err:
            mcaps = self._mcap_files()
            if len(mcaps) != 1:
                raise BagError(f"{self.path}: cannot open bag: {err}") from None
            log.warning(
                "%s: cannot be opened indexed (%s); reading it sequentially to salvage it", self.path, err
            )
            self._salvage = _McapSalvage(mcaps[0])
            return
        self._reader = reader
        self._check_definitions(reader.connections)

    def close(self) -> None:
        """Close the underlying reader."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        self._salvage = None

    def _check_definitions(self, connections: Iterable[Connection]) -> None:
        for conn in connections:
            if conn.msgtype in self.schema_conflicts or not conn.msgdef.data:
                continue
            if conn.msgdef.format.name != "MSG":
                continue
            diffs = compare_definitions(conn.msgtype, conn.msgdef.data)
            if diffs:
                self.schema_conflicts[conn.msgtype] = diffs
                log.warning(
                    "%s: the bag's definition of %s differs from ours (the bag's is used): %s",
                    self.path,
                    conn.msgtype,
                    "; ".join(diffs),
                )

    @property
    def is_salvage(self) -> bool:
        """True when the bag is damaged and is being read sequentially."""
        return self._salvage is not None

    def _require(self) -> AnyReader:
        if self._reader is None:
            if self._salvage is not None:
                raise BagError(
                    f"{self.path}: the bag is damaged; only sequential reading (messages()) is possible"
                )
            raise BagError(f"{self.path}: bag is not open; use `with BagReader(path) as bag:`")
        return self._reader

    # -- reading -------------------------------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, TopicSummary]:
        """Topic name -> summary (type, count, record-time range), from the bag index."""
        reader = self._require()
        out: dict[str, TopicSummary] = {}
        for name, info in sorted(reader.topics.items()):
            out[name] = TopicSummary(name, info.msgtype or "", info.msgcount)
        return out

    @property
    def start_ns(self) -> int:
        """Record time of the first message (int64 ns)."""
        return self._require().start_time

    @property
    def end_ns(self) -> int:
        """Record time just after the last message (int64 ns)."""
        return self._require().end_time

    def messages(self, topics: Iterable[str] | None = None, raw: bool = True) -> Iterator[BagMessage]:
        """Iterate messages of `topics` (all when None) in record-time order.

        Other topics are never deserialised. With `raw=False` each message is deserialised with the bag's own
        definitions (ours where the bag carries none). A damaged MCAP yields its readable messages in file order,
        then raises `BagTruncatedError`.
        """
        wanted = None if topics is None else set(topics)
        if self._salvage is not None:
            yield from self._salvage_messages(wanted, raw)
            return
        reader = self._require()
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        try:
            for conn, t_ns, data in reader.messages(connections=conns):
                payload = data if raw else reader.deserialize(data, conn.msgtype)
                yield BagMessage(conn.topic, conn.msgtype, t_ns, payload)
        except AnyReaderError as err:
            raise BagError(f"{self.path}: read error: {err}") from None

    def _salvage_messages(self, wanted: set[str] | None, raw: bool) -> Iterator[BagMessage]:
        assert self._salvage is not None
        store = self._salvage.typestore
        for channel, record in self._salvage.messages():
            if wanted is not None and channel.topic not in wanted:
                continue
            schema = self._salvage.schemas[channel.schema_id]
            payload: Any = record.data
            if not raw:
                payload = store.deserialize_cdr(record.data, schema.name)
            yield BagMessage(channel.topic, schema.name, record.log_time, payload)

    def deserialize(self, data: bytes, msgtype: str) -> Any:
        """Deserialise one raw message of `msgtype` with the bag's definitions."""
        if self._salvage is not None:
            return self._salvage.typestore.deserialize_cdr(data, msgtype)
        return self._require().deserialize(data, msgtype)

    def scan_topics(self) -> dict[str, TopicStats]:
        """Per-topic count, serialized bytes and record-time range, from one raw pass over the bag.

        On a damaged bag this raises `BagTruncatedError` after the pass; use `BagTruncatedError.partial`
        (the stats of what was readable) to report it.
        """
        stats: dict[str, TopicStats] = {}
        try:
            for msg in self.messages(raw=True):
                cur = stats.get(msg.topic)
                if cur is None:
                    stats[msg.topic] = TopicStats(
                        msg.topic, msg.msgtype, 1, len(msg.data), msg.log_time_ns, msg.log_time_ns
                    )
                else:
                    stats[msg.topic] = TopicStats(
                        msg.topic,
                        msg.msgtype,
                        cur.count + 1,
                        cur.bytes + len(msg.data),
                        min(cur.first_ns, msg.log_time_ns),
                        max(cur.last_ns, msg.log_time_ns),
                    )
        except BagTruncatedError as err:
            err.partial = dict(sorted(stats.items()))
            raise
        return dict(sorted(stats.items()))


class BagWriter:
    """Write a rosbag2 directory with one zstd-chunked MCAP file (deterministic bytes).

    Example:
        with BagWriter(out_dir) as bag:
            bag.add_topic("/vectornav/imu", "sensor_msgs/msg/Imu")
            bag.write("/vectornav/imu", t_ns, bag.new("sensor_msgs/msg/Imu", ...))
    """

    def __init__(self, path: str | Path, typestore: Typestore | None = None) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: already exists; choose a new output directory or delete it first.")
        self.typestore = typestore or rig_typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._connections: dict[str, tuple[Connection, str]] = {}
        self.count = 0

    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._writer.close()

    @property
    def mcap_path(self) -> Path:
        """The storage file inside the bag directory."""
        return self.path / f"{self.path.name}.mcap"

    def new(self, msgtype: str, **fields: Any) -> Any:
        """Build a message object of `msgtype` (e.g. ``sensor_msgs/msg/Imu``) from keyword fields."""
        return self.typestore.types[msgtype](**fields)

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Declare a topic before writing to it."""
        if topic in self._connections:
            raise BagError(f"{self.path}: topic {topic} declared twice")
        conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
        self._connections[topic] = (conn, msgtype)

    def write(self, topic: str, log_time_ns: int, msg: Any) -> None:
        """Serialise `msg` to CDR and write it with bag record time `log_time_ns` (int64 ns)."""
        conn, msgtype = self._connections[topic]
        self._writer.write(conn, int(log_time_ns), self.typestore.serialize_cdr(msg, msgtype))
        self.count += 1

    def write_raw(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Write pre-serialised CDR bytes (used to inject malformed messages in fault simulations)."""
        conn, _ = self._connections[topic]
        self._writer.write(conn, int(log_time_ns), data)
        self.count += 1

