"""glibc malloc tuning: freed megabyte buffers are reused instead of being faulted in afresh."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

from tests.conftest import REPO_ROOT

_CHURN = """
import resource, sys, threading
sys.path.insert(0, {root!r})
if {tuned}:
    from pipeline.malloc_tuning import keep_freed_memory
    assert keep_freed_memory()
def churn():  # chunk-sized buffers of varying size made and dropped, a few smaller ones kept a while
    kept = []
    for i in range(200):
        buffer = bytearray(1_100_000 + (i % 7) * 50_000)
        kept.append(bytearray(300_000))
        if len(kept) > 3:
            kept.pop(0)
        del buffer
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
worker = threading.Thread(target=churn)  # a thread's own malloc arena, as the chunk reader's
worker.start()
worker.join()
churn()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _page_faults(tuned: bool) -> int:
    code = _CHURN.format(root=str(REPO_ROOT), tuned=tuned)
    return int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt thresholds are glibc's")
def test_freed_buffers_are_reused_not_faulted_in_again() -> None:
    default, tuned = _page_faults(False), _page_faults(True)
    assert tuned * 3 < default, (tuned, default)  # here: about 2,000 against 19,000 minor page faults
