"""Decompressed chunks shared by forked readers: the same messages as private reads, each chunk decompressed once,
no hang when a reader stops early, a clear error when one dies or a chunk is damaged."""

from __future__ import annotations

import multiprocessing
import os
import signal
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from pipeline import mcap_chunks
from pipeline.errors import BagError
from pipeline.mcap_chunks import McapChunks
from pipeline.shared_chunks import SharedChunks

CTX = multiprocessing.get_context("fork")
TOPICS = ("/a", "/b", "/c", "/d")


def _write_mcap(path: Path, n: int = 1500, seed: int = 0) -> None:
    """Four topics of random-sized blobs (payload = message number), zstd chunks of a few kB; log times in order
    but shuffled in every third stretch of 100 messages, where chunk time ranges overlap (groups of several)."""
    rng = np.random.default_rng(seed)
    with path.open("wb") as f:
        w = Writer(f, chunk_size=3000, compression=CompressionType.ZSTD)
        w.start(profile="ros2")
        sid = w.register_schema(name="t/msg/Blob", encoding="ros2msg", data=b"uint8[] buf")
        channels = [w.register_channel(topic=t, message_encoding="cdr", schema_id=sid) for t in TOPICS]
        for i in range(n):
            t = i * 200 + (int(rng.integers(0, 40)) * 1000 if i // 100 % 3 == 1 else 0)
            data = i.to_bytes(4, "little") * int(rng.integers(1, 80))
            w.add_message(channel_id=channels[int(rng.integers(0, 4))], log_time=t, publish_time=t, data=data)
        w.finish()


def _open(path: Path) -> McapChunks:
    chunks = McapChunks.open(path)
    assert chunks is not None
    return chunks


def _read(chunks: McapChunks, ids: set[int], share: SharedChunks | None, number: int,
          stop_after: int | None = None) -> list[tuple[int, int, bytes]]:
    out = []
    messages = chunks.messages(ids, None if share is None else share.reader(number))
    for item in messages:
        out.append(item)
        if stop_after is not None and len(out) == stop_after:
            messages.close()
            break
    return out


def _child(send: Connection, chunks: McapChunks, ids: set[int], share: SharedChunks, number: int,
           stop_after: int | None, die_after: int | None) -> None:
    try:
        if die_after is not None:
            for k, _ in enumerate(chunks.messages(ids, share.reader(number))):
                if k == die_after:
                    os.kill(os.getpid(), signal.SIGKILL)
        send.send(("ok", _read(chunks, ids, share, number, stop_after)))
    except BagError as err:
        send.send(("bag_error", str(err)))


def _shared_read(chunks: McapChunks, id_sets: list[set[int]], share: SharedChunks,
                 stop_after: dict[int, int] | None = None, die_after: dict[int, int] | None = None) -> list[Any]:
    """Process 0 (here) and one forked child per further id set read at once; each one's result (or error)."""
    stop_after, die_after = stop_after or {}, die_after or {}
    children = []
    for number, ids in enumerate(id_sets[1:], start=1):
        receive, send = CTX.Pipe(duplex=False)
        child = CTX.Process(target=_child, args=(send, chunks, ids, share, number, stop_after.get(number),
                                                 die_after.get(number)))
        child.start()
        send.close()
        children.append((child, receive))
    try:
        results: list[Any] = [("ok", _read(chunks, id_sets[0], share, 0, stop_after.get(0)))]
    except BagError as err:
        results = [("bag_error", str(err))]
    for child, receive in children:
        try:
            results.append(receive.recv())
        except EOFError:
            results.append(("died", None))
        child.join(timeout=30)
        assert child.exitcode is not None, "a reader hung"
    share.close()
    return results


def _split(chunks: McapChunks, parts: list[list[str]]) -> list[set[int]]:
    return [chunks.channel_ids(set(p)) for p in parts]


def _plan(chunks: McapChunks, id_sets: list[set[int]], **kwargs: Any) -> SharedChunks:
    share = SharedChunks.plan(chunks.path, [chunks.groups(ids) for ids in id_sets],
                              [c.uncompressed_size for c in chunks.chunks], **kwargs)
    assert share is not None
    return share


@pytest.mark.parametrize(("parts", "ring_bytes"), [
    ([["/a", "/b"], ["/c", "/d"]], 1),  # the smallest ring the groups allow: slots are reused, readers wait
    ([["/a"], ["/b", "/c", "/d"]], 1),
    ([["/a"], ["/b"], ["/c", "/d"]], 1),  # three readers
    ([["/a", "/c"], ["/b", "/d"]], 2**20),  # room to run ahead
])
def test_shared_reads_deliver_what_private_reads_do_each_chunk_decompressed_once(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, parts: list[list[str]], ring_bytes: int) -> None:
    path = tmp_path / "x.mcap"
    _write_mcap(path)
    chunks = _open(path)
    id_sets = _split(chunks, parts)
    private = [list(chunks.messages(ids)) for ids in id_sets]
    assert all(len(p) > 100 for p in private)
    groups = [chunks.groups(ids) for ids in id_sets]
    assert max(len(g) for gs in groups for g in gs) > 1  # overlapping chunks: groups of several
    decompressed = CTX.RawArray("i", len(chunks.chunks))  # chunk number -> times decompressed, all processes
    real = mcap_chunks._chunk_records

    def counting(path: Path, fd: int, chunk: Any) -> bytes:
        decompressed[chunks.chunks.index(chunk)] += 1
        return real(path, fd, chunk)

    monkeypatch.setattr(mcap_chunks, "_chunk_records", counting)
    share = _plan(chunks, id_sets, ring_bytes=ring_bytes)
    if ring_bytes == 1:
        assert share.slots < len(chunks.chunks) // 2  # the ring wraps many times
    results = _shared_read(chunks, id_sets, share)
    assert [r[0] for r in results] == ["ok"] * len(parts)
    assert [r[1] for r in results] == private
    read = {p for gs in groups for g in gs for p in g}
    assert [decompressed[p] for p in sorted(read)] == [1] * len(read)


@pytest.mark.parametrize("stopper", [0, 1])
def test_a_reader_that_stops_early_does_not_hold_up_the_others(tmp_path: Path, stopper: int) -> None:
    path = tmp_path / "x.mcap"
    _write_mcap(path)
    chunks = _open(path)
    id_sets = _split(chunks, [["/a", "/b"], ["/c", "/d"]])
    private = [list(chunks.messages(ids)) for ids in id_sets]
    results = _shared_read(chunks, id_sets, _plan(chunks, id_sets, ring_bytes=1), stop_after={stopper: 20})
    assert results[stopper] == ("ok", private[stopper][:20])
    assert results[1 - stopper] == ("ok", private[1 - stopper])


def test_a_reader_that_dies_is_a_bag_error_for_the_others(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    _write_mcap(path)
    chunks = _open(path)
    id_sets = _split(chunks, [["/a", "/b"], ["/c", "/d"]])
    results = _shared_read(chunks, id_sets, _plan(chunks, id_sets, ring_bytes=1, poll_s=0.05), die_after={1: 10})
    assert results[1] == ("died", None)
    assert results[0][0] == "bag_error"
    assert "decode process 1" in results[0][1] and "ended" in results[0][1] and str(path) in results[0][1]


def test_a_damaged_chunk_is_a_bag_error_for_every_reader_that_needs_it(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    _write_mcap(path)
    chunk = _open(path).chunks[7]
    raw = bytearray(path.read_bytes())
    raw[chunk.chunk_start_offset + chunk.chunk_length - 20] ^= 0xFF  # inside the compressed records
    path.write_bytes(bytes(raw))
    chunks = _open(path)
    id_sets = _split(chunks, [["/a", "/b"], ["/c", "/d"]])
    assert all(any(7 in g for g in chunks.groups(ids)) for ids in id_sets)  # both readers need chunk 7
    results = _shared_read(chunks, id_sets, _plan(chunks, id_sets, ring_bytes=1))
    for kind, text in results:
        assert kind == "bag_error" and f"chunk at byte {chunk.chunk_start_offset}" in text and "damaged" in text


def test_plan_shares_only_between_readers_and_within_its_memory_bound(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    _write_mcap(path)
    chunks = _open(path)
    sizes = [c.uncompressed_size for c in chunks.chunks]
    id_sets = _split(chunks, [["/a", "/b"], ["/c", "/d"]])
    groups = [chunks.groups(ids) for ids in id_sets]
    assert SharedChunks.plan(path, groups[:1], sizes) is None  # one reader: nothing to share
    assert SharedChunks.plan(path, [groups[0], []], sizes) is None
    share = _plan(chunks, id_sets, ring_bytes=1)
    needed = share.slots  # the ring the groups need: each reader's current and next group fit
    for gs in groups:
        for a, b in zip(gs, gs[1:], strict=False):
            assert max(b) - min(a) < needed
    assert share.slot_bytes == max(sizes[p] for gs in groups for g in gs for p in g)
    share.close()
    assert SharedChunks.plan(path, groups, sizes, max_bytes=needed * share.slot_bytes - 1) is None
    bigger = _plan(chunks, id_sets, ring_bytes=2 * needed * share.slot_bytes)
    assert bigger.slots == 2 * needed
    bigger.close()
    read = {p for gs in groups for g in gs for p in g}
    whole = _plan(chunks, id_sets, ring_bytes=2**40)
    assert whole.slots == len(read)  # never more slots than chunks read
    whole.close()
    with pytest.raises(ValueError, match="planned for other channels"):
        list(chunks.messages(set(), _plan(chunks, id_sets).reader(0)))  # reads no chunk: not what was planned
