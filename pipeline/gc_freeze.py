"""Leave the objects that exist before a long allocation-heavy loop out of the garbage collector's scans.

Why: a decode pass makes a few small container objects per message (views, rows, reorder entries), so the
collector runs its oldest-generation scan every few thousand messages, over every object the process holds:
imported modules, the typestore, numba's registries, pyarrow. On the mini bag that was 0.1-0.2 s of CPU.
`gc.freeze` moves the objects that exist at its call to a permanent generation that no scan visits; collection
of everything made later is unchanged (cycles are still collected). `gc.unfreeze` on leaving puts them back,
so a long-running process (a test session, a dask worker) collects them again later.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def existing_objects_frozen() -> Iterator[None]:
    """Within the block, the collector does not scan the objects that existed when it was entered."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
