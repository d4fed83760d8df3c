"""Raw messages of an indexed MCAP file, in rosbags' order, at a tenth of rosbags' cost per message.

Why our own: rosbags' MCAP reader spends about 17 us a message beyond decompression (a BytesIO per record, a
NamedTuple per message, a Python `heapq.merge` over every chunk), as much as our decoders spend on the message
itself. This reader scans each decompressed chunk's records with `struct.unpack_from` over one buffer and sorts
with numpy: about 2 us a message (`bench/bench_decode.py`).

Order (the same sequence rosbags' `AnyReader.messages` gives for one MCAP file): by log time; equal log times
in different chunks by chunk offset; equal log times in one chunk in file order. Chunks are taken in groups
whose log-time ranges (from the chunk index) overlap; a group is read, decompressed and sorted as one, and the
next group is decompressed on one background thread while this one is delivered (zstd and lz4 release the
GIL). Memory: two groups' uncompressed bytes (a group is one chunk in a recorder's file). Processes that decode
one bag together can share the decompressed chunks instead (`share`, `pipeline.shared_chunks`).

A chunk whose record, size or CRC does not check out raises `BagError` naming the file and the chunk's offset.
Files this reader does not take (no chunk index, a compression other than none/zstd/lz4, several storage files)
stay with rosbags: see `BagReader.messages`.
"""

from __future__ import annotations

import functools
import os
import struct
import zlib
from collections.abc import Callable, Generator, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import lz4.frame
import numpy as np
from backports import zstd
from mcap.reader import make_reader
from mcap.records import ChunkIndex

from pipeline.errors import BagError
from pipeline.shared_chunks import ChunkReader, SharedChunks

_DECOMPRESS: dict[str, Callable[[bytes], bytes]] = {
    "": bytes,
    "zstd": zstd.decompress,
    "lz4": lz4.frame.decompress,
}
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, record length, start, end, uncompressed size, uncompressed crc
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE_HEAD = struct.Struct("<HIQ")  # channel id, sequence, log time (publish time follows)
_OP_CHUNK = 0x06
_OP_MESSAGE = 0x05
_MESSAGE_HEAD_BYTES = 22  # channel id, sequence, log time, publish time


@dataclass(frozen=True)
class McapChannel:
    """A channel of the file: its topic and message type (the schema's name, as rosbags names it)."""

    topic: str
    msgtype: str


class McapChunks:
    """Indexed MCAP file read chunk by chunk (see the module docstring).

    `channels`: channel id -> McapChannel, for every channel with a schema. Build with `McapChunks.open(path)`,
    which returns None for a file this reader does not take.
    """

    def __init__(self, path: Path, chunks: list[ChunkIndex], channels: dict[int, McapChannel]) -> None:
        self.path = path
        self.chunks = sorted(chunks, key=lambda c: (c.message_start_time, c.chunk_start_offset))
        self.channels = channels

    @classmethod
    def open(cls, path: Path) -> McapChunks | None:
        """The reader for `path`, or None when its summary has no chunk index or a compression not handled."""
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None or not summary.chunk_indexes:
            return None
        if any(c.compression not in _DECOMPRESS for c in summary.chunk_indexes):
            return None
        channels = {cid: McapChannel(ch.topic, summary.schemas[ch.schema_id].name)
                    for cid, ch in summary.channels.items() if ch.schema_id in summary.schemas}
        return cls(path, list(summary.chunk_indexes), channels)

    def channel_ids(self, topics: set[str] | None) -> set[int]:
        """The ids of the channels of `topics` (all when None)."""
        return {cid for cid, c in self.channels.items() if topics is None or c.topic in topics}

    def messages(self, channel_ids: set[int],
                 shared: ChunkReader | None = None) -> Generator[tuple[int, int, bytes], None, None]:
        """(channel id, log time ns, message bytes) of the chosen channels, in rosbags' order.

        `shared`: this process's reader of the chunks shared with other decode processes (`share`), planned for
        these very channels; None decompresses every chunk here.
        """
        groups = self.groups(channel_ids)
        if shared is not None and shared.share.groups[shared.number] != groups:
            raise ValueError(f"{self.path}: the shared chunks were planned for other channels of process "
                             f"{shared.number}")
        if not groups:
            return
        load = self._load if shared is None else self._shared_loader(shared)
        fd = os.open(self.path, os.O_RDONLY)
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-chunks")
        try:
            ahead: Future[list[tuple[int, bytes | memoryview]]] = pool.submit(load, fd, groups[0])
            for k in range(len(groups)):
                loaded = ahead.result()
                if k + 1 < len(groups):
                    ahead = pool.submit(load, fd, groups[k + 1])
                yield from _sorted_messages(self.path, loaded, channel_ids)
                if shared is not None:
                    shared.release(groups[k])
        finally:
            if shared is not None:
                shared.leave()  # first: a loading thread waiting in the share gives up
            pool.shutdown(wait=True, cancel_futures=True)
            os.close(fd)

    def groups(self, channel_ids: set[int]) -> list[list[int]]:
        """Numbers (into `chunks`) of the chunks holding a chosen channel, in groups of overlapping log-time
        ranges, in time order."""
        groups: list[list[int]] = []
        group_end = -1
        for number, chunk in enumerate(self.chunks):
            listed = chunk.message_index_offsets
            if listed and not channel_ids.intersection(listed):
                continue  # its message index lists no chosen channel
            if groups and chunk.message_start_time <= group_end:
                groups[-1].append(number)
                group_end = max(group_end, chunk.message_end_time)
            else:
                groups.append([number])
                group_end = chunk.message_end_time
        return groups

    def share(self, channel_sets: list[set[int]]) -> SharedChunks | None:
        """The decompressed chunks shared by processes about to be forked, one channel set each (the first is
        this process's), or None when sharing would not pay or not fit (`pipeline.shared_chunks`)."""
        return SharedChunks.plan(self.path, [self.groups(ids) for ids in channel_sets],
                                 [c.uncompressed_size for c in self.chunks])

    def _load(self, fd: int, group: list[int]) -> list[tuple[int, bytes | memoryview]]:
        """(chunk offset, decompressed records) of each chunk of a group."""
        return [(self.chunks[p].chunk_start_offset, _chunk_records(self.path, fd, self.chunks[p])) for p in group]

    def _shared_loader(self, shared: ChunkReader) -> Callable[[int, list[int]], list[tuple[int, bytes | memoryview]]]:
        def load(fd: int, group: list[int]) -> list[tuple[int, bytes | memoryview]]:
            return [(self.chunks[p].chunk_start_offset,
                     shared.acquire(p, functools.partial(_chunk_records, self.path, fd, self.chunks[p])))
                    for p in group]
        return load


def _chunk_records(path: Path, fd: int, chunk: ChunkIndex) -> bytes:
    """The decompressed records of one chunk, its record header, size and CRC checked."""
    offset = chunk.chunk_start_offset
    record = os.pread(fd, chunk.chunk_length, offset)
    where = f"{path}: MCAP chunk at byte {offset}"
    if len(record) != chunk.chunk_length or len(record) < _CHUNK_HEAD.size + 4:
        raise BagError(f"{where}: the file ends inside the chunk; the file is damaged (re-copy it)")
    opcode, _length, _start, _end, size, crc = _CHUNK_HEAD.unpack_from(record, 0)
    if opcode != _OP_CHUNK:
        raise BagError(f"{where}: the summary's chunk index points at a record of opcode {opcode:#x}, not a chunk; "
                       "the file is damaged (re-copy it)")
    pos = _CHUNK_HEAD.size
    (n_name,) = _U32.unpack_from(record, pos)
    pos += 4 + n_name
    (n_data,) = _U64.unpack_from(record, pos)
    pos += 8
    compressed = record[pos:pos + n_data]
    try:
        data = _DECOMPRESS[chunk.compression](compressed)
    except Exception as err:  # zstd.ZstdError, lz4's RuntimeError: a damaged payload
        raise BagError(f"{where}: its {chunk.compression} payload does not decompress ({err}); the file is "
                       "damaged (re-copy it)") from None
    if len(data) != size:
        raise BagError(f"{where}: decompresses to {len(data)} bytes, its header says {size}; the file is damaged")
    if crc and zlib.crc32(data) != crc:
        raise BagError(f"{where}: CRC mismatch; the file is damaged (re-copy it)")
    return data


def _sorted_messages(path: Path, loaded: list[tuple[int, bytes | memoryview]],
                     channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
    """The chosen messages of a group's chunks, sorted by (log time, chunk offset, file order)."""
    times: list[int] = []
    owners: list[int] = []  # index into `loaded`
    spans: list[tuple[int, int, int]] = []  # (channel id, data start, data stop)
    for k, (offset, data) in enumerate(loaded):
        n = len(data)
        pos = 0
        while pos < n:
            if pos + _RECORD_HEAD.size > n:
                raise BagError(f"{path}: MCAP chunk at byte {offset}: a record header is cut at byte {pos} of the "
                               "chunk; the file is damaged")
            opcode, length = _RECORD_HEAD.unpack_from(data, pos)
            body = pos + _RECORD_HEAD.size
            pos = body + length
            if pos > n:
                raise BagError(f"{path}: MCAP chunk at byte {offset}: a record runs past the chunk's end; the file "
                               "is damaged")
            if opcode != _OP_MESSAGE:
                continue
            if length < _MESSAGE_HEAD_BYTES:
                raise BagError(f"{path}: MCAP chunk at byte {offset}: a message record of {length} bytes (at "
                               f"least {_MESSAGE_HEAD_BYTES}); the file is damaged")
            channel, _seq, log_time = _MESSAGE_HEAD.unpack_from(data, body)
            if channel in channel_ids:
                times.append(log_time)
                owners.append(k)
                spans.append((channel, body + _MESSAGE_HEAD_BYTES, pos))
    if not times:
        return
    t = np.array(times, dtype=np.uint64)
    if len(loaded) == 1 and bool(np.all(t[1:] >= t[:-1])):
        order: range | list[int] = range(len(times))
    else:  # lexsort sorts by its last key first
        chunk_offsets = np.array([loaded[k][0] for k in owners], dtype=np.uint64)
        order = np.lexsort((np.arange(len(times)), chunk_offsets, t)).tolist()
    for i in order:
        channel, start, stop = spans[i]
        yield channel, times[i], bytes(loaded[owners[i]][1][start:stop])  # bytes, never a view: slots are reused
