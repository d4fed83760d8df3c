"""glibc malloc settings for streaming stages: keep freed memory for reuse instead of handing it back to the
kernel and faulting it in again.

Why: a decode allocates and frees buffers of about a megabyte many times a second (each decompressed MCAP chunk,
Parquet pages, event arrays). With glibc's defaults a freed buffer at the top of the heap beyond the trim
threshold (a few MB, adjusted as it goes) is returned to the kernel, so the next one is page-faulted in afresh.
On the mini bag this cost 0.1-0.2 s of CPU (8-10 % of the decode's wall time on two cores).

`keep_freed_memory` sets the mmap threshold (blocks below it come from the heap, so they can be reused) and the
trim threshold (free memory kept at the top of the heap) for this process and the processes it forks after.
Memory stays mapped up to the trim threshold once freed; peak memory is unchanged (`bench/bench_decode.py` prints
peak PSS). Elsewhere than glibc (musl, macOS) it does nothing.
"""

from __future__ import annotations

import ctypes
import logging

log = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1  # glibc's mallopt parameter numbers (malloc.h)
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 * 2**20  # glibc's own largest dynamic mmap threshold on 64-bit
TRIM_THRESHOLD_BYTES = 128 * 2**20


def keep_freed_memory(mmap_threshold: int = MMAP_THRESHOLD_BYTES, trim_threshold: int = TRIM_THRESHOLD_BYTES) -> bool:
    """Set glibc's mmap and trim thresholds (bytes); False where the C library has no `mallopt`."""
    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library this interpreter runs on
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, mmap_threshold) == 1 and mallopt(M_TRIM_THRESHOLD, trim_threshold) == 1
    if not ok:
        log.debug("mallopt refused the thresholds; the allocator keeps its defaults")
    return ok
