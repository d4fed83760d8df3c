"""Decompressed MCAP chunks shared by the forked processes that decode one bag: each chunk is decompressed once.

Why: a recorder's chunks each hold every topic, so every decode process (`stages.decode.parallel`) would
decompress the whole bag itself. zstd is most of a raw read's cost: 0.32 s of CPU per process on the 15 s mini
bag, a sixth of the decode's CPU.

How: before forking, the parent plans a `SharedChunks` from the chunk groups each process will read
(`McapChunks.groups`). Decompressed chunks live in a ring of equal slots in one anonymous shared mmap; chunk
number p (its place in `McapChunks.chunks`) goes to slot p % slots. The first process to need a chunk claims its
slot, decompresses the chunk and copies it in; the others wait until it is there and read it from there. A slot
takes chunk p only once its previous chunk has been released by every process that reads it (`readers`).

No wait can close a cycle when each process holds fewer than `slots` consecutive chunk numbers at a time (the
group it is delivering and the one it is loading): the smallest chunk anyone waits for then has its slot's
previous chunk behind every process that has not released it, and those are not waiting. `plan` sizes the ring
so. Memory: slots x the largest uncompressed chunk, whatever the bag's length; a bag whose groups would need more
than `max_bytes` is not shared (each process then decompresses what it reads, as one process does).

A process that stops reading early gives back what it held and would still have read (`ChunkReader.leave`), so
no other process waits on it. One that dies without doing so is noticed by the waits of the others (they look
every `poll_s`) and makes them raise `BagError`.
"""

from __future__ import annotations

import contextlib
import mmap
import multiprocessing
import os
import time
from collections.abc import Callable
from pathlib import Path

from pipeline.errors import BagError

DEFAULT_RING_BYTES = 64 * 2**20  # the ring's size when the groups need fewer slots (run-ahead between processes)
DEFAULT_MAX_BYTES = 256 * 2**20  # a bag whose groups need a larger ring is not shared
POLL_S = 1.0  # how often a wait looks whether the processes it may wait on are still there
UNSTARTED_S = 60.0  # a process that has not started reading this long after the plan counts as gone

_EMPTY, _WRITING, _READY, _FAILED = 0, 1, 2, 3
_LEFT = -1  # the pid entry of a process that has left


class ChunkReaderLeftError(Exception):
    """Raised in a process's loading thread when the process has left the share while the thread waited."""


class SharedChunks:
    """The ring and its bookkeeping, in shared memory (see the module docstring). Build it with `plan` before
    forking; each process reads through `reader(number)`; the parent `close`s it after the children ended.

    Args:
        path: the MCAP file (for error messages).
        groups: per process (0 = the parent), its chunk groups as lists of chunk numbers, in reading order.
        n_chunks: how many chunks the file has.
        slots, slot_bytes: the ring: how many slots, each of how many bytes (at least the largest chunk read).
        poll_s: how often a wait looks at the other processes.
    """

    def __init__(self, path: Path, groups: list[list[list[int]]], n_chunks: int, slots: int, slot_bytes: int,
                 poll_s: float = POLL_S) -> None:
        ctx = multiprocessing.get_context("fork")
        self.path = path
        self.groups = groups
        self.slots = slots
        self.slot_bytes = slot_bytes
        self.poll_s = poll_s
        self.planned_at = time.monotonic()
        self.cond = ctx.Condition(ctx.Lock())
        self.readers = ctx.RawArray("i", n_chunks)  # chunk number -> processes that have not released it yet
        for process_groups in groups:
            for group in process_groups:
                for p in group:
                    self.readers[p] += 1
        self.occupant = ctx.RawArray("q", [-1] * slots)  # slot -> chunk number held (-1: none yet)
        self.state = ctx.RawArray("b", slots)  # slot -> _EMPTY / _WRITING / _READY / _FAILED
        self.length = ctx.RawArray("q", slots)  # slot -> bytes of the chunk held
        self.pids = ctx.RawArray("q", len(groups))  # process number -> pid (0: not started, _LEFT: left)
        self.ring = mmap.mmap(-1, slots * slot_bytes)  # anonymous and MAP_SHARED: the children see it

    @classmethod
    def plan(cls, path: Path, groups: list[list[list[int]]], chunk_bytes: list[int],
             ring_bytes: int = DEFAULT_RING_BYTES, max_bytes: int = DEFAULT_MAX_BYTES,
             poll_s: float = POLL_S) -> SharedChunks | None:
        """A share for `groups` (per process, chunk numbers; see the class), or None when there is nothing to
        share (fewer than two processes read chunks) or the ring would need more than `max_bytes`.

        `chunk_bytes`: each chunk's uncompressed size. The ring has the slots its groups need (each process's
        current and next group, spanned by chunk number) or, when more fit, as many as fit in `ring_bytes` (at
        most one per chunk read).
        """
        reading = [g for g in groups if g]
        if len(reading) < 2:
            return None
        read = {p for process_groups in groups for group in process_groups for p in group}
        slot_bytes = max(chunk_bytes[p] for p in read)
        needed = 1 + max(max(b) - min(a) for process_groups in reading
                         for a, b in zip(process_groups, process_groups[1:] + [process_groups[-1]], strict=True))
        slots = max(needed, min(len(read), ring_bytes // max(slot_bytes, 1)))  # never more slots than chunks read
        if needed * slot_bytes > max_bytes or slot_bytes == 0:
            return None
        return cls(path, groups, len(chunk_bytes), slots, slot_bytes, poll_s)

    def reader(self, number: int) -> ChunkReader:
        """The reading end of process `number` (0 = the parent), in that process."""
        return ChunkReader(self, number)

    def close(self) -> None:
        """Unmap the ring (in the parent, once every process has stopped reading)."""
        with contextlib.suppress(BufferError):  # a view of a slot still referenced (by an error's traceback):
            self.ring.close()  # unmapped when it goes


class ChunkReader:
    """One process's use of a `SharedChunks`: `acquire` each chunk (on its loading thread), `release` a group once
    delivered, `leave` at the end (also when stopping early; leaving again does nothing). As a context manager it
    leaves on exit."""

    def __init__(self, share: SharedChunks, number: int) -> None:
        self.share = share
        self.number = number
        self.pending = {p for group in share.groups[number] for p in group}  # read later or held, not released
        self.left = False
        with share.cond:
            share.pids[number] = os.getpid()

    def __enter__(self) -> ChunkReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.leave()

    def acquire(self, p: int, decompress: Callable[[], bytes]) -> memoryview | bytes:
        """Chunk p's records: a view of its slot once some process has put them there (this one when it is
        the first to need them, calling `decompress`). Valid until `release`. Where the process that
        decompressed it failed, `decompress` here (which raises the same error)."""
        share = self.share
        s = p % share.slots
        with share.cond:
            while True:
                if self.left:
                    raise ChunkReaderLeftError(p)
                held = share.occupant[s]
                if held == p and share.state[s] == _READY:
                    start = s * share.slot_bytes
                    return memoryview(share.ring)[start:start + share.length[s]]
                if held == p and share.state[s] == _FAILED:
                    break
                if held < p and share.state[s] != _WRITING and (held < 0 or share.readers[held] == 0):
                    share.occupant[s] = p
                    share.state[s] = _WRITING
                    return self._write(p, s, decompress)
                if held > p:  # a bug: chunk p was released by every reader before this one read it
                    raise AssertionError(f"chunk {p}: slot {s} already holds chunk {held}")
                self._wait()
        return decompress()

    def _write(self, p: int, s: int, decompress: Callable[[], bytes]) -> memoryview:
        """Decompress chunk p into slot s (claimed: _WRITING) outside the lock; then mark it ready (or failed)."""
        share = self.share
        share.cond.release()
        try:
            data = decompress()
            if len(data) > share.slot_bytes:
                raise AssertionError(f"chunk {p}: {len(data)} bytes, more than a slot's {share.slot_bytes}")
            start = s * share.slot_bytes
            share.ring[start:start + len(data)] = data
        except BaseException:
            with share.cond:
                share.state[s] = _FAILED
                share.cond.notify_all()
            raise
        finally:
            share.cond.acquire()
        share.length[s] = len(data)
        share.state[s] = _READY
        share.cond.notify_all()
        return memoryview(share.ring)[start:start + len(data)]

    def release(self, chunks: list[int]) -> None:
        """This process is done with `chunks` (their views must not be used any more)."""
        share = self.share
        with share.cond:
            for p in chunks:
                if p in self.pending:
                    self.pending.remove(p)
                    share.readers[p] -= 1
            share.cond.notify_all()

    def leave(self) -> None:
        """Give back every chunk this process holds or would still read, so that no other process waits on it."""
        share = self.share
        with share.cond:
            self.left = True
            for p in self.pending:
                share.readers[p] -= 1
            self.pending.clear()
            share.pids[self.number] = _LEFT
            share.cond.notify_all()

    def _wait(self) -> None:
        """Wait (lock held) for a change; every `poll_s` without one, `BagError` if a process that may hold
        what this one waits for is gone."""
        share = self.share
        if share.cond.wait(share.poll_s):
            return
        for number, pid in enumerate(share.pids):
            if number == self.number or pid == _LEFT:
                continue
            if pid == 0 and time.monotonic() - share.planned_at < UNSTARTED_S:
                continue
            if pid == 0 or not _alive(pid):
                raise BagError(
                    f"{share.path}: decode process {number} (pid {pid or 'not started'}) ended while the decode "
                    "processes shared the bag's decompressed chunks; its own error, if any, is reported above. "
                    "Set OCTO_DECODE_PROCESSES=1 to decode in one process.")


def _alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie, dead but not yet waited for by its parent, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True  # no /proc: os.kill's answer stands
    return stat.rsplit(")", 1)[-1].split()[0] not in ("Z", "X")
