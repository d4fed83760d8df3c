"""Bag access without ROS: rosbag2 directories (MCAP or sqlite3), bare `.mcap` files and ROS 1 `.bag` files.

Reading goes through rosbags' `AnyReader` (indexed, time-ordered, only the chosen topics are read). The raw
messages of a bag of one indexed MCAP file come from our chunk reader (`pipeline.mcap_chunks`: rosbags' order at
a tenth of its per-message cost); rosbags still deserialises them. Where rosbags cannot open a bag:

- a valid MCAP with a schema rosbags cannot parse (`ros2idl` as rosidl writes it, with `#include` lines; an
  unknown schema or message encoding) is read with the `mcap` indexed reader, each schema parsed on its own
  (`schema_types`: `ros2msg` with nested `MSG:` sections, `ros2idl` with `IDL:` sections); a topic whose schema
  still cannot be parsed is listed in `BagReader.unsupported` (topic -> reason) and never delivered;
- a damaged MCAP (no valid footer or summary, e.g. a recording cut short), ROS 1 `.bag` (cut short, index
  unreadable) or rosbag2 sqlite3 `.db3` (cut short, malformed pages) is read sequentially: every message in the
  readable part is delivered, in file order (which is record order for a recorder), and then
  `BagTruncatedError` (`BagDamagedError` for ROS 1 / sqlite3) names the file, the byte offset of the first
  unreadable record (-1 for sqlite3) and how many messages were read;
- an empty (0-byte) storage file is `BagEmptyError` ("empty", never "truncated").

Type definitions embedded in a bag take precedence over ours (`schemas/msg`); where they differ from ours the
differences are listed in `BagReader.schema_conflicts` (and logged) so that a stage can report them.

Writing (`BagWriter`) produces a rosbag2 directory (metadata.yaml + one `.mcap`) with zstd-compressed chunks and
our custom types, deterministically: the same messages give the same bytes.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable, Generator, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from pipeline.cdr_views import CDR_LE, VIEW_TYPES, compiled_view
from pipeline.config import SAFE_LOADER
from pipeline.errors import BagError, BagTruncatedError
from pipeline.mcap_chunks import McapChunks
from pipeline.shared_chunks import ChunkReader, SharedChunks
from schemas.messages import compare_definitions, rig_typestore, same_definitions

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
    info = yaml.load(meta_path.read_text(), Loader=SAFE_LOADER)["rosbag2_bagfile_information"]
    return [path / rel for rel in info.get("relative_file_paths", [])]


# Packet types of other driver versions that carry the same bytes as one of ours: registered under their own
# names when a typestore lacks them, so that a bag without embedded definitions (rosbag2 sqlite3 before
# version 8) still deserialises. A bag's embedded definition always wins.
_ALIAS_DEFINITIONS = {
    "ouster_ros/msg/PacketMsg": "uint8[] buf",  # ouster-ros for ROS 1, and for ROS 2 before 0.10
}


def _with_aliases(store: Typestore) -> Typestore:
    missing = {name: text for name, text in _ALIAS_DEFINITIONS.items() if name not in store.fielddefs}
    for name, text in missing.items():
        store.register(get_types_from_msg(text, name))
    return store


_IDL_SEPARATOR = "=" * 80 + "\n"


class BagEmptyError(BagError):
    """A bag (storage) file with no bytes at all: nothing was recorded."""


class UnsupportedSchemaError(BagError):
    """An MCAP schema (or message encoding) that cannot be turned into a type: its topic is not decodable."""


def schema_types(name: str, encoding: str, data: bytes) -> dict[str, Any]:
    """The rosbags type definitions an MCAP schema holds (its own type and every nested one).

    `ros2msg`: the concatenated `.msg` text (`MSG: pkg/msg/Type` sections after `===` separators for nested types);
    `ros2idl`: one IDL document, or `IDL: pkg/msg/Type` sections; the `#include` lines rosidl writes are dropped
    (the included types are sections of the same schema; rosbags' IDL grammar does not accept them). Anything else
    raises `UnsupportedSchemaError` naming the encoding.
    """
    text = data.decode("utf-8", errors="replace")
    try:
        if encoding == "ros2msg":
            return dict(get_types_from_msg(text, name))
        if encoding == "ros2idl":
            sections = text.split(_IDL_SEPARATOR)[1:] if text.startswith(_IDL_SEPARATOR + "IDL: ") else [text]
            types: dict[str, Any] = {}
            for section in sections:
                body = section.split("\n", 1)[1] if section.startswith("IDL: ") else section
                body = "\n".join(line for line in body.splitlines() if not line.lstrip().startswith("#"))
                types.update(get_types_from_idl(body))
            return types
    except Exception as err:  # rosbags raises its parser's own error types with the grammar position
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise UnsupportedSchemaError(f"schema {name} ({encoding}) could not be parsed: {first[:200]}") from None
    raise UnsupportedSchemaError(f"schema {name}: encoding {encoding!r} is not supported (ros2msg, ros2idl are)")


def _register_types(store: Typestore, types: dict[str, Any]) -> None:
    """Register `types` in `store`; a type already there (e.g. a Header embedded by several schemas) is kept."""
    fresh = {k: v for k, v in types.items() if k not in store.fielddefs}
    if fresh:
        store.register(fresh)


class _McapIndexed:
    """An MCAP with a valid summary that rosbags cannot open (a schema it cannot parse, e.g. `ros2idl` with the
    `#include` lines rosidl writes): read with the `mcap` indexed reader, types from the file's own schemas
    (`schema_types`); a topic whose schema or message encoding cannot be decoded is `unsupported` (topic ->
    reason), listed with its count, and never delivered."""

    def __init__(self, path: Path) -> None:
        self.path = path
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None or summary.statistics is None:
            raise BagError(f"{path}: MCAP without a summary section")
        self.summary = summary
        self.statistics = summary.statistics
        self.typestore = get_typestore(Stores.EMPTY)
        self.unsupported: dict[str, str] = {}
        self.msgtypes: dict[int, str] = {}  # channel id -> msgtype of decodable channels
        parsed: dict[int, str | None] = {}  # schema id -> None (ok) or the reason it is not
        for cid, channel in sorted(summary.channels.items()):
            schema = summary.schemas.get(channel.schema_id)
            if schema is None:
                self.unsupported[channel.topic] = "the channel has no schema"
                continue
            if schema.id not in parsed:
                try:
                    _register_types(self.typestore, schema_types(schema.name, schema.encoding, schema.data))
                    parsed[schema.id] = None
                except (UnsupportedSchemaError, TypesysError) as err:
                    parsed[schema.id] = str(err)
            reason = parsed[schema.id]
            if reason is None and channel.message_encoding != "cdr":
                reason = f"message encoding {channel.message_encoding!r} is not supported (cdr is)"
            if reason is None and schema.name not in self.typestore.fielddefs:
                reason = f"schema {schema.name} does not define the type {schema.name}"
            if reason is not None:
                self.unsupported[channel.topic] = f"{schema.name}: {reason}"
                log.warning("%s: topic %s is not decodable: %s", path, channel.topic, reason)
            else:
                self.msgtypes[cid] = schema.name
        counts = summary.statistics.channel_message_counts
        self.topics: dict[str, TopicSummary] = {}
        for cid, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            cur = self.topics.get(channel.topic)
            n = counts.get(cid, 0) + (cur.count if cur else 0)
            self.topics[channel.topic] = TopicSummary(channel.topic, schema.name if schema else "", n)

    def messages(self, wanted: set[str] | None) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, msgtype, log_time_ns, raw CDR) of decodable channels in log-time order."""
        topics = [c.topic for cid, c in self.summary.channels.items() if cid in self.msgtypes
                  and (wanted is None or c.topic in wanted)]
        if not topics:
            return
        with self.path.open("rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages(topics=topics, log_time_order=True):
                if channel.id in self.msgtypes:
                    yield channel.topic, self.msgtypes[channel.id], message.log_time, message.data


class _McapSalvage:
    """Sequential reader of a damaged MCAP file: yields messages until the first unreadable record."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.typestore = get_typestore(Stores.EMPTY)
        self.unsupported: dict[str, str] = {}  # topic -> why its messages cannot be deserialised

    def _register(self, channel: Channel) -> None:
        schema = self.schemas.get(channel.schema_id)
        if schema is None or schema.name in self.typestore.fielddefs or channel.topic in self.unsupported:
            return
        try:
            _register_types(self.typestore, schema_types(schema.name, schema.encoding, schema.data))
        except (UnsupportedSchemaError, TypesysError) as err:
            self.unsupported[channel.topic] = str(err)
            log.warning("%s: topic %s is not decodable: %s", self.path, channel.topic, err)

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


    def raw(self) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, msgtype, log_time_ns, CDR bytes) in file order, then `BagTruncatedError` at the damage."""
        for channel, record in self.messages():
            schema = self.schemas.get(channel.schema_id)
            if schema is not None:
                yield channel.topic, schema.name, record.log_time, record.data

    def deserialize(self, data: bytes, msgtype: str) -> Any:
        """A message from its CDR bytes, with the file's own types."""
        return self.typestore.deserialize_cdr(data, msgtype)


class BagDamagedError(BagTruncatedError):
    """A damaged ROS 1 `.bag` or sqlite3 `.db3` (cut short, malformed pages): everything before the damage was
    delivered. `offset` is the byte offset (ROS 1) or -1 (sqlite3, whose damage is not at one offset)."""

    def __init__(self, path: str, offset: int, messages_read: int, lost: str) -> None:
        super().__init__(path, offset, messages_read, lost)
        where = f"at byte offset {offset}" if offset >= 0 else "(sqlite3 database)"
        BagError.__init__(self, f"{path}: bag is truncated or corrupt {where}: {lost}. {messages_read} messages "
                                "before the damage were read. Re-copy the recording if possible; otherwise the "
                                "readable part is usable as is.")


def _ros1_msgtype(name: str) -> str:
    """`sensor_msgs/Imu` -> `sensor_msgs/msg/Imu` (rosbags' ROS 2 style names, as `AnyReader` gives them)."""
    pkg, _, typ = name.partition("/")
    return name if "/msg/" in name or not typ else f"{pkg}/msg/{typ}"


def _ros1_fields(header: bytes) -> dict[str, bytes]:
    fields, pos = {}, 0
    while pos + 4 <= len(header):
        n = int.from_bytes(header[pos:pos + 4], "little")
        name, _, value = header[pos + 4:pos + 4 + n].partition(b"=")
        fields[name.decode("latin-1")] = value
        pos += 4 + n
    return fields


class _Ros1Salvage:
    """Sequential reader of a damaged ROS 1 bag (v2.0): the records in file order, chunks decompressed (none,
    bz2, lz4; a chunk cut short yields the complete records its readable part holds), types from each
    connection's own message definition. Yields until the damage, then raises `BagDamagedError`."""

    MAGIC = b"#ROSBAG V2.0\n"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.typestore = get_typestore(Stores.EMPTY)
        self.unsupported: dict[str, str] = {}
        self.connections: dict[int, tuple[str, str]] = {}  # conn id -> (topic, msgtype)

    def _connection(self, fields: dict[str, bytes], data: bytes) -> None:
        conn = int.from_bytes(fields.get("conn", b"\0\0\0\0")[:4], "little")
        info = _ros1_fields(data)
        topic = fields.get("topic", info.get("topic", b"")).decode("utf-8", "replace")
        msgtype = _ros1_msgtype(info.get("type", b"").decode("utf-8", "replace"))
        self.connections[conn] = (topic, msgtype)
        if msgtype not in self.typestore.fielddefs and topic not in self.unsupported:
            try:
                definition = info.get("message_definition", b"").decode("utf-8", "replace")
                _register_types(self.typestore, dict(get_types_from_msg(definition, msgtype)))
            except (TypesysError, Exception) as err:  # rosbags' parser raises its own grammar errors
                self.unsupported[topic] = f"{msgtype}: message definition could not be parsed ({err})"

    def _records(self, buf: bytes, base: int) -> Iterator[tuple[int, dict[str, bytes], bytes]]:
        """(offset, header fields, data) of the complete records in `buf`; stops at the first incomplete one."""
        pos = 0
        while pos + 4 <= len(buf):
            hlen = int.from_bytes(buf[pos:pos + 4], "little")
            if pos + 8 + hlen > len(buf):
                return
            dlen = int.from_bytes(buf[pos + 4 + hlen:pos + 8 + hlen], "little")
            end = pos + 8 + hlen + dlen
            if end > len(buf):
                return
            yield base + pos, _ros1_fields(buf[pos + 4:pos + 4 + hlen]), buf[pos + 8 + hlen:end]
            pos = end

    @staticmethod
    def _decompress(compression: bytes, data: bytes) -> bytes:
        """The chunk's records; for a cut chunk, as much as decompresses."""
        if compression == b"none":
            return data
        if compression == b"bz2":
            import bz2

            return bz2.BZ2Decompressor().decompress(data)
        if compression == b"lz4":
            import lz4.frame

            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
        raise ValueError(f"chunk compression {compression!r} is not supported")

    def raw(self) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, msgtype, log_time_ns, ROS 1 bytes) in file order, then `BagDamagedError` at the damage."""
        data = self.path.read_bytes()
        if not data.startswith(self.MAGIC):
            raise BagError(f"{self.path}: not a ROS 1 bag v2.0 (no '#ROSBAG V2.0' magic)")
        count, pos, problem = 0, len(self.MAGIC), ""
        while pos < len(data):
            records = list(self._records(data[pos:], pos))[:1]
            if not records:
                problem = "the record starting there is cut short (recording cut short)"
                # a chunk cut inside its data: deliver the complete records of its readable part
                hlen = int.from_bytes(data[pos:pos + 4], "little") if pos + 4 <= len(data) else 0
                fields = _ros1_fields(data[pos + 4:pos + 4 + hlen]) if pos + 4 + hlen <= len(data) else {}
                if fields.get("op") == b"\x05":
                    try:
                        inner = self._decompress(fields.get("compression", b"none"), data[pos + 8 + hlen:])
                    except Exception:  # a cut compressed stream may fail outright: nothing more to salvage
                        inner = b""
                    for item in self._chunk(inner):
                        count += 1
                        yield item
                break
            offset, fields, body = records[0]
            op = fields.get("op", b"")
            try:
                if op == b"\x05":
                    for item in self._chunk(self._decompress(fields.get("compression", b"none"), body)):
                        count += 1
                        yield item
                elif op == b"\x07":
                    self._connection(fields, body)
                elif op == b"\x02":
                    message = self._message(fields, body)
                    if message is not None:
                        count += 1
                        yield message
            except (ValueError, OSError, EOFError) as err:
                problem = f"the record there cannot be read ({type(err).__name__}: {err})"
                break
            pos = offset + 8 + len(body) + int.from_bytes(data[offset:offset + 4], "little")
        if problem:
            raise BagDamagedError(str(self.path), pos, count, problem + "; every message from there on is lost")
        raise BagDamagedError(str(self.path), pos, count, "the bag's index could not be read, its records could")

    def _chunk(self, buf: bytes) -> Iterator[tuple[str, str, int, bytes]]:
        for _, fields, body in self._records(buf, 0):
            if fields.get("op") == b"\x07":
                self._connection(fields, body)
            elif fields.get("op") == b"\x02":
                item = self._message(fields, body)
                if item is not None:
                    yield item

    def _message(self, fields: dict[str, bytes], body: bytes) -> tuple[str, str, int, bytes] | None:
        conn = int.from_bytes(fields.get("conn", b"\0\0\0\0")[:4], "little")
        if conn not in self.connections:
            return None
        t = fields.get("time", b"\0" * 8)
        t_ns = int.from_bytes(t[:4], "little") * 1_000_000_000 + int.from_bytes(t[4:8], "little")
        topic, msgtype = self.connections[conn]
        return topic, msgtype, t_ns, body

    def deserialize(self, data: bytes, msgtype: str) -> Any:
        """A message from its ROS 1 bytes, with the bag's own types."""
        return self.typestore.deserialize_ros1(data, msgtype)


class _Db3Salvage:
    """Sequential reader of a damaged rosbag2 sqlite3 file: the rows of `messages` in row order until the first
    unreadable page, then `BagDamagedError`; types from the file's `message_definitions` table where it has one,
    else ours."""

    def __init__(self, path: Path, typestore: Typestore) -> None:
        import sqlite3

        self.path = path
        self.typestore = typestore
        self.unsupported: dict[str, str] = {}
        try:
            self.db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
            # a file cut short has fewer pages than its header says, which SQLite refuses as corrupt unless the
            # schema is "writable" (the connection stays read-only): the pages that are there become readable
            self.db.execute("PRAGMA writable_schema=ON")
            rows = self.db.execute("SELECT id, name, type FROM topics").fetchall()
        except sqlite3.DatabaseError as err:
            raise BagError(f"{path}: damaged sqlite3 bag whose topic table cannot be read ({err})") from None
        self.topics = {int(i): (str(n), str(t)) for i, n, t in rows}
        try:
            defs = self.db.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions").fetchall()
        except sqlite3.DatabaseError:
            defs = []
        for msgtype, encoding, text in defs:
            try:
                types = schema_types(msgtype, encoding, text.encode() if isinstance(text, str) else text)
                _register_types(self.typestore, types)
            except (UnsupportedSchemaError, TypesysError):
                pass  # ours (or none) stays; a type that is still unknown is reported below
        for topic, msgtype in self.topics.values():
            if msgtype not in self.typestore.fielddefs:
                self.unsupported[topic] = f"{msgtype}: no message definition in the bag or ours"

    def raw(self) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, msgtype, log_time_ns, CDR bytes) in row order, then `BagDamagedError` at the damage."""
        import sqlite3

        count = 0
        try:
            # row by row: a batch fetch would lose the readable rows of the batch that meets the damage
            for topic_id, t_ns, data in self.db.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id"):
                if int(topic_id) in self.topics:
                    topic, msgtype = self.topics[int(topic_id)]
                    count += 1
                    yield topic, msgtype, int(t_ns), bytes(data)
        except sqlite3.DatabaseError as err:
            raise BagDamagedError(str(self.path), -1, count, f"the database is damaged ({err}); the messages in "
                                  "its unreadable pages are lost") from None
        finally:
            self.db.close()
        raise BagDamagedError(str(self.path), -1, count, "the database could not be opened indexed; every row of "
                              "its messages table was read")

    def deserialize(self, data: bytes, msgtype: str) -> Any:
        """A message from its CDR bytes."""
        return self.typestore.deserialize_cdr(data, msgtype)


_Salvage = _McapSalvage | _Ros1Salvage | _Db3Salvage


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
        self.default_typestore = _with_aliases(typestore or rig_typestore())
        self._own_types = typestore is None  # the default typestore holds our definitions
        self._views: dict[str, Callable[[bytes], Any]] = {}  # msgtype -> compiled view (pipeline.cdr_views)
        self._reader: AnyReader | None = None
        self._salvage: _Salvage | None = None
        self._indexed: _McapIndexed | None = None
        self._chunks: McapChunks | None = None  # our raw reader of a one-MCAP bag rosbags opened
        self.schema_conflicts: dict[str, list[str]] = {}

    # -- opening -------------------------------------------------------------------------------------------
    def __enter__(self) -> BagReader:
        self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def check_not_empty(self) -> None:
        """`BagEmptyError` when a storage file of the bag has no bytes at all (nothing was recorded)."""
        empty = [p for p in self._storage() if p.is_file() and p.stat().st_size == 0]
        if empty:
            raise BagEmptyError(f"{empty[0]}: the bag file is empty (0 bytes): nothing was recorded in it")

    def _storage(self) -> list[Path]:
        return [self.path] if self.path.is_file() else _storage_files(self.path)

    def _mcap_files(self) -> list[Path]:
        if self.path.is_file():
            return [self.path] if self.path.suffix == ".mcap" else []
        return [p for p in _storage_files(self.path) if p.suffix == ".mcap"]

    def open(self) -> None:
        """Open the bag; a damaged MCAP switches to sequential salvage reading (see module docstring)."""
        if self.path.is_dir():
            _storage_files(self.path)  # a clear error when metadata.yaml is missing
        self.check_not_empty()
        try:
            reader = AnyReader([self.path], default_typestore=self.default_typestore)
            reader.open()
        except (AnyReaderError, KeyError, ValueError, AssertionError) as err:  # rosbags: KeyError on an unknown
            # schema / message encoding, AssertionError on an unexpected IDL header
            mcaps = self._mcap_files()
            others = [] if mcaps else [p for p in self._storage() if p.suffix in (".bag", ".db3")]
            if len(others) == 1 and others[0].is_file():
                log.warning("%s: cannot be opened indexed (%s); reading it sequentially to salvage it",
                            self.path, str(err).splitlines()[0] if str(err) else err)
                self._salvage = (_Ros1Salvage(others[0]) if others[0].suffix == ".bag"
                                 else _Db3Salvage(others[0], self.default_typestore))
                return
            if len(mcaps) != 1:
                raise BagError(f"{self.path}: cannot open bag: {err}") from None
            try:
                self._indexed = _McapIndexed(mcaps[0])
            except (McapError, BagError, EOFError, ValueError, KeyError, struct.error) as why:
                log.warning("%s: cannot be opened indexed (%s; %s); reading it sequentially to salvage it",
                            self.path, str(err).splitlines()[0] if str(err) else err, why)
                self._salvage = _McapSalvage(mcaps[0])
                return
            log.warning("%s: rosbags cannot open it (%s); read with the mcap reader, its schemas parsed one by one",
                        self.path, str(err).splitlines()[0] if str(err) else err)
            return
        self._reader = reader
        self._check_definitions(reader.connections, reader.typestore.fielddefs, cdr=reader.is2)
        self._chunks = self._chunk_reader(reader)

    def _chunk_reader(self, reader: AnyReader) -> McapChunks | None:
        """`McapChunks` for a bag of one MCAP file whose channels are rosbags' connections (else None)."""
        mcaps = self._mcap_files()
        if not reader.is2 or len(self._storage()) != 1 or len(mcaps) != 1:
            return None
        chunks = McapChunks.open(mcaps[0])
        if chunks is None:
            return None
        ours = {(c.topic, c.msgtype) for c in chunks.channels.values()}
        if ours != {(c.topic, c.msgtype) for c in reader.connections}:
            return None
        return chunks

    def close(self) -> None:
        """Close the underlying reader."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        self._salvage = None
        self._indexed = None
        self._chunks = None

    def _check_definitions(self, connections: Iterable[Connection], theirs: dict, cdr: bool) -> None:
        """Record (and log) definitions that differ from ours; enable a view for a CDR type that is ours.
        `theirs`: the bag's definitions as rosbags parsed them (fielddefs)."""
        differs: set[str] = set()
        for conn in connections:
            if conn.msgdef.data and conn.msgdef.format.name != "MSG":
                differs.add(conn.msgtype)  # an IDL definition: not compared, so no view
            if conn.msgtype in self.schema_conflicts or not conn.msgdef.data:
                continue
            if conn.msgdef.format.name != "MSG":
                continue
            diffs = compare_definitions(conn.msgtype, theirs)
            if diffs:
                self.schema_conflicts[conn.msgtype] = diffs
                log.warning(
                    "%s: the bag's definition of %s differs from ours (the bag's is used): %s",
                    self.path,
                    conn.msgtype,
                    "; ".join(diffs),
                )
        if cdr and self._own_types:
            fielddefs = self.default_typestore.fielddefs
            self._views = {}
            for conn in connections:  # a view only where the bag defines the type, and all nested in it, as ours
                t = conn.msgtype
                if t not in VIEW_TYPES or t in differs or t in self.schema_conflicts:
                    continue
                if conn.msgdef.data and not same_definitions(t, theirs, fielddefs):
                    continue
                view = compiled_view(t, fielddefs)
                if view is not None:
                    self._views[t] = view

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
    def unsupported(self) -> dict[str, str]:
        """Topic -> why its messages cannot be deserialised (a schema that does not parse, an unknown schema or
        message encoding); such topics are listed in `topics` but `messages()` never delivers them."""
        if self._indexed is not None:
            return dict(self._indexed.unsupported)
        return dict(self._salvage.unsupported) if self._salvage is not None else {}

    @property
    def topics(self) -> dict[str, TopicSummary]:
        """Topic name -> summary (type, count, record-time range), from the bag index."""
        if self._indexed is not None:
            return dict(sorted(self._indexed.topics.items()))
        reader = self._require()
        out: dict[str, TopicSummary] = {}
        for name, info in sorted(reader.topics.items()):
            out[name] = TopicSummary(name, info.msgtype or "", info.msgcount)
        return out

    @property
    def start_ns(self) -> int:
        """Record time of the first message (int64 ns)."""
        if self._indexed is not None:
            return int(self._indexed.statistics.message_start_time)
        return self._require().start_time

    @property
    def end_ns(self) -> int:
        """Record time just after the last message (int64 ns)."""
        if self._indexed is not None:
            return int(self._indexed.statistics.message_end_time) + 1
        return self._require().end_time

    @property
    def fork_safe(self) -> bool:
        """Whether a child forked from this process may read this open bag: our chunk reader reads with a
        descriptor of its own; rosbags' readers share their file positions with the parent."""
        return self._chunks is not None

    def share_chunks(self, topic_groups: list[list[str]]) -> SharedChunks | None:
        """Decompressed chunks shared by processes about to be forked from this one, one topic group each (the
        first is this process's), so that each chunk is decompressed once (`pipeline.shared_chunks`); each
        process then reads its group with `shared=share.reader(its number)`. None when the bag is not read by
        our chunk reader or sharing would not fit."""
        if self._chunks is None:
            return None
        return self._chunks.share([self._chunks.channel_ids(set(group)) for group in topic_groups])

    def messages(self, topics: Iterable[str] | None = None, raw: bool = True,
                 shared: ChunkReader | None = None) -> Generator[BagMessage, None, None]:
        """Iterate messages of `topics` (all when None) in record-time order.

        Other topics are never deserialised. With `raw=False` each message is deserialised with the bag's own
        definitions (ours where the bag carries none). A damaged MCAP yields its readable messages in file order,
        then raises `BagTruncatedError`. `shared`: this process's reader of chunks shared with other processes
        (`share_chunks`, planned with these topics).
        """
        wanted = None if topics is None else set(topics)
        if shared is not None and self._chunks is None:
            raise ValueError(f"{self.path}: shared chunks given for a bag our chunk reader does not read")
        if self._salvage is not None:
            yield from self._salvage_messages(wanted, raw)
            return
        if self._indexed is not None:
            store = self._indexed.typestore
            for topic, msgtype, t_ns, data in self._indexed.messages(wanted):
                yield BagMessage(topic, msgtype, t_ns, data if raw else store.deserialize_cdr(data, msgtype))
            return
        reader = self._require()
        if self._chunks is not None:
            channels = self._chunks.channels
            for cid, t_ns, data in self._chunks.messages(self._chunks.channel_ids(wanted), shared):
                channel = channels[cid]
                payload = data if raw else reader.deserialize(data, channel.msgtype)
                yield BagMessage(channel.topic, channel.msgtype, t_ns, payload)
            return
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
        salvage = self._salvage
        for topic, msgtype, t_ns, data in salvage.raw():
            if (wanted is not None and topic not in wanted) or topic in salvage.unsupported:
                continue
            yield BagMessage(topic, msgtype, t_ns, data if raw else salvage.deserialize(data, msgtype))

    def deserialize(self, data: bytes, msgtype: str) -> Any:
        """Deserialise one raw message of `msgtype` with the bag's definitions (a compiled view for the decode's
        message types when the bag's definition is ours: `pipeline.cdr_views`)."""
        view = self._views.get(msgtype)
        if view is not None and data[:2] == CDR_LE:
            return view(data)
        if self._salvage is not None:
            return self._salvage.deserialize(data, msgtype)
        if self._indexed is not None:
            return self._indexed.typestore.deserialize_cdr(data, msgtype)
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

