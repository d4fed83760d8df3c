"""Dask fan-out: every item runs in a worker process, failures are reported per item."""

from __future__ import annotations

import os

from pipeline.execution import run_per_sequence


def _square_or_fail(x: int) -> tuple[int, int]:
    if x == 3:
        raise ValueError("three is bad input")
    return x * x, os.getpid()


def test_run_per_sequence_on_a_local_cluster() -> None:
    results = run_per_sequence(_square_or_fail, [1, 2, 3, 4], n_workers=2)
    assert [r.item for r in results] == [1, 2, 3, 4]
    assert [r.value[0] for r in results if r.error is None] == [1, 4, 16]
    assert results[2].error == "ValueError: three is bad input"
    assert all(r.value[1] != os.getpid() for r in results if r.error is None)  # ran in worker processes
