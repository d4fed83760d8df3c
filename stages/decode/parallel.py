"""Decoding one bag in several processes: forked children decode some of its streams, the parent the rest.

Why: the decode of one bag is bound by one core's Python (the per-message bookkeeping of the dispatcher and the
writers, numba's set-up for the EVT3 kernel), while its streams are independent. Each process reads the bag
itself (only the chunks holding its topics) and writes its own streams into the one staging directory; the
parent merges the children's stream records (`ShardWriter.merge_part`) and pass results and writes the one
manifest. The output is the same, file for file and manifest included, whatever the number of processes.

Processes: `OCTO_DECODE_PROCESSES` (an integer >= 1; default 2, at most the CPUs this process may use; 1 decodes
in this process). One process is used anyway for a damaged bag read sequentially, inside a daemonic process
(a dask worker: `octo batch` fans out over sequences instead), and for a bag of one unit.

Partition: a unit is one stream, except that every video and camera-metadata topic forms one unit (a video
stream joins the metadata topic of its camera, which may be another stream). Units are dealt, costliest first,
to the least loaded process; a unit's cost is its message count times the per-message cost of its kind
(`COST_US_PER_MESSAGE`, measured on the mini bag on a 2-core machine). The split changes only the time taken.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.context import ForkProcess

from pipeline.errors import ConfigError, OctoError
from pipeline.shards import ShardPart, ShardWriter
from stages.decode.dispatcher import PassResult
from stages.decode.router import Route

PROCESSES_ENV = "OCTO_DECODE_PROCESSES"
DEFAULT_PROCESSES = 2
COST_US_PER_MESSAGE = {"events": 90, "lidar_packets": 80, "video": 90}  # every other kind: OTHER_COST_US
OTHER_COST_US = 30
_CAMERA_KINDS = ("video", "image_meta")

# A pass over some topics of the bag, in the calling process: (topics, process number; 0 = the parent) -> result.
Pass = Callable[[list[str], int], PassResult]


class DecodeProcessError(OctoError):
    """A decode child process failed or ended without a result."""


@dataclass(frozen=True)
class TopicLoad:
    """A routed topic with its message count (from the bag index)."""

    route: Route
    messages: int


def decode_processes() -> int:
    """How many processes decode one bag (see the module docstring)."""
    text = os.environ.get(PROCESSES_ENV)
    if multiprocessing.current_process().daemon:
        return 1
    if text is None:
        usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        return max(1, min(DEFAULT_PROCESSES, usable))
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise ConfigError(f"{PROCESSES_ENV}={text!r}: give a whole number of processes >= 1 (1 decodes in one "
                          "process)")
    return n


def partition(loads: list[TopicLoad], processes: int) -> list[list[str]]:
    """Topics per process (non-empty groups only, the costliest first); a unit's topics stay together."""
    units: dict[str, list[TopicLoad]] = {}
    for load in loads:
        key = "video+camera-metadata" if load.route.kind in _CAMERA_KINDS else load.route.stream
        units.setdefault(key, []).append(load)
    cost = {k: sum(t.messages * COST_US_PER_MESSAGE.get(t.route.kind, OTHER_COST_US) for t in ts)
            for k, ts in units.items()}
    groups: list[list[str]] = [[] for _ in range(max(1, processes))]
    load_us = [0] * len(groups)
    for key in sorted(units, key=lambda k: (-cost[k], k)):
        least = min(range(len(groups)), key=lambda i: (load_us[i], i))
        groups[least] += [t.route.topic for t in units[key]]
        load_us[least] += cost[key]
    order = sorted(range(len(groups)), key=lambda i: (-load_us[i], i))
    return [groups[i] for i in order if groups[i]]


def run_passes(groups: list[list[str]], here: Pass, forked: Pass, shards: ShardWriter) -> PassResult:
    """A pass over each group of topics, the first `here`, the others `forked` in children; merged results.

    A child that raises re-raises its error here (an `OctoError` as itself, anything else as a
    `DecodeProcessError` with the child's traceback); the other children are stopped. When this process's own pass
    fails with an `OctoError` after a child has sent its failure, the child's error is raised.
    """
    ctx = multiprocessing.get_context("fork")
    children: list[tuple[ForkProcess, Connection, list[str]]] = []
    try:
        for number, topics in enumerate(groups[1:], start=1):
            receive, send = ctx.Pipe(duplex=False)
            process = ctx.Process(target=_child, args=(send, forked, topics, number, shards), name="octo-decode")
            process.start()
            send.close()
            children.append((process, receive, topics))
        try:
            results = [here(groups[0], 0)]
        except OctoError:  # a child that failed first is the cause (this process may only have found it gone)
            for process, receive, topics in children:
                if receive.poll():
                    _receive(process, receive, topics)  # raises the child's error; an "ok" falls through
            raise
        for process, receive, topics in children:
            result, part = _receive(process, receive, topics)
            shards.merge_part(part)
            results.append(result)
    finally:
        for process, receive, _ in children:
            if process.is_alive():
                process.terminate()
            process.join()
            receive.close()
    return PassResult.merge(results)


def _child(send: Connection, one_pass: Pass, topics: list[str], number: int, shards: ShardWriter) -> None:
    """A forked child: the pass over `topics`, its streams written as a part of the parent's output."""
    with send:
        try:
            shards.start_part()
            result = one_pass(topics, number)
            send.send(("ok", result, shards.finish_part()))
        except OctoError as err:
            send.send(("octo_error", _portable(err), traceback.format_exc()))
        except BaseException:  # a bug: the parent reports it with this traceback
            send.send(("error", None, traceback.format_exc()))


def _portable(err: OctoError) -> OctoError:
    """`err` if it survives pickling (the trip to the parent), else a DecodeProcessError with its text."""
    try:
        pickle.loads(pickle.dumps(err))
    except Exception:  # an error class whose constructor takes other arguments than its message
        return DecodeProcessError(f"{type(err).__name__}: {err}")
    return err


def _receive(child: multiprocessing.process.BaseProcess, receive: Connection,
             topics: list[str]) -> tuple[PassResult, ShardPart]:
    try:
        kind, payload, extra = receive.recv()
    except EOFError:
        child.join()
        raise DecodeProcessError(
            f"the decode process for topics {topics} ended without a result (exit code {child.exitcode}; "
            f"out of memory?); set {PROCESSES_ENV}=1 to decode in one process") from None
    if kind == "ok":
        return payload, extra
    if kind == "octo_error":
        raise payload
    raise DecodeProcessError(f"the decode process for topics {topics} failed:\n{extra}")
