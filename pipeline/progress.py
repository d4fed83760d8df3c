"""Progress bars for long loops: shown on a terminal, silent otherwise (CI, dvc logs, dask workers).

`progress(iterable, total=..., desc=...)` wraps an iterable in a tqdm bar written to stderr when stderr is a
TTY and `CI` is not set; otherwise it returns the iterable unchanged (no output, no overhead).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def bars_enabled() -> bool:
    """True when a person is watching: stderr is a terminal and this is not CI."""
    return sys.stderr.isatty() and not os.environ.get("CI")


def progress(iterable: Iterable[T], total: float | None = None, desc: str = "", unit: str = "it",
             position: int = 0) -> Iterable[T]:
    """`iterable`, with a progress bar on a terminal (see the module docstring); `position`: its line, when
    several processes show bars at once. Without a bar it is `iterable` itself (no wrapper per item)."""
    if not bars_enabled():
        return iterable
    return tqdm(iterable, total=total, desc=desc, unit=unit, leave=False, dynamic_ncols=True, position=position)
