"""Fan-out of per-sequence stage runs over dask.distributed.

`run_per_sequence(task, items, scheduler)` submits `task(item)` for every item and gathers the results, each
task in its own worker process with one thread (native code such as open3d, numba and kiss-icp sets its thread
pools per process). The cluster is, in order: the `scheduler` address given, `DASK_SCHEDULER_ADDRESS` from the
environment (e.g. a dask-jobqueue SLURMCluster started by the user), or a LocalCluster with one worker per core.
Tasks return small values (exit codes, paths); data always goes to shard directories on shared storage.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dask.distributed import Client, LocalCluster

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TaskResult:
    """Outcome of one item: its return value, or the error message when it raised."""

    item: Any
    value: Any = None
    error: str | None = None


def _client(scheduler: str | None, n_workers: int | None) -> tuple[Client, LocalCluster | None]:
    # imported here, not at module level: dask.distributed takes 0.5 s to import, and every `octo` command
    # imports this module through the CLI while only `octo batch` needs a cluster
    from dask.distributed import Client, LocalCluster

    address = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")
    if address:
        return Client(address), None
    workers = n_workers or max(1, os.cpu_count() or 1)
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def run_per_sequence(task: Callable[[Any], Any], items: Sequence[Any], scheduler: str | None = None,
                     n_workers: int | None = None) -> list[TaskResult]:
    """Run `task(item)` for every item on a dask cluster; results in the order of `items`.

    A task that raises is reported in its TaskResult (type and message), and the other tasks still run.
    """
    from dask.distributed import as_completed

    client, cluster = _client(scheduler, n_workers)
    try:
        futures = {client.submit(task, item, pure=False, key=f"seq-{i}"): i for i, item in enumerate(items)}
        results: list[TaskResult | None] = [None] * len(items)
        for future in as_completed(futures):
            i = futures[future]
            try:
                results[i] = TaskResult(items[i], value=future.result())
            except Exception as err:  # reported per item, never lost
                log.error("%s failed: %s: %s", items[i], type(err).__name__, err)
                results[i] = TaskResult(items[i], error=f"{type(err).__name__}: {err}")
        return [r for r in results if r is not None]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
