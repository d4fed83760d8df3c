"""Bounded-memory buffers between per-message decoding and a Parquet `TableWriter`.

`ColumnBuffer` collects numpy column blocks (one block per packet, e.g. a packet's CD events) and `RowBuffer`
collects one tuple per message; both hand the writer one large batch every `flush_rows` rows, so the cost of
building Arrow tables is paid per batch, not per message, and memory stays bounded: `bound_part_rows` also
caps the writer's rows per Parquet part so that wide rows do not pile up a large pending part. Batch and part
sizes come from `DecodeParams` (`event_flush_rows`, `message_flush_rows`, `part_bytes`, `min_part_rows`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.shards import ShardWriter, TableWriter
from stages.decode.params import DecodeParams

_VARIABLE_WIDTH_BYTES = 32  # assumed width of a string/binary value when sizing parts


def _value_bytes(dtype: pa.DataType) -> int:
    try:
        return max(1, dtype.bit_width // 8)
    except ValueError:  # variable width (string, binary)
        return _VARIABLE_WIDTH_BYTES


def bound_part_rows(writer: TableWriter, params: DecodeParams) -> None:
    """Lower `writer`'s rows per part so that a pending part holds about `params.part_bytes` (wide rows, fewer
    rows), but never below `params.min_part_rows`."""
    row_bytes = sum(_value_bytes(f.type) for f in writer.schema)
    writer.rows_per_part = min(writer.rows_per_part, max(params.min_part_rows, params.part_bytes // max(1, row_bytes)))


class ColumnBuffer:
    """Numpy column blocks for one table of `shards`; `add(**columns)` takes equal-length 1-D arrays.

    `flush_rows`: rows collected before they are handed to the writer (default `params.event_flush_rows`).
    """

    def __init__(self, shards: ShardWriter, stream: str, schema: pa.Schema, params: DecodeParams,
                 flush_rows: int | None = None) -> None:
        self.writer = shards.table(stream, schema)
        bound_part_rows(self.writer, params)
        self.schema = schema
        self.flush_rows = params.event_flush_rows if flush_rows is None else flush_rows
        self.rows = 0
        self._blocks: list[dict[str, np.ndarray]] = []
        self._pending = 0

    def add(self, **columns: np.ndarray) -> None:
        """Queue one block of rows (every schema column, same length)."""
        n = len(next(iter(columns.values())))
        if n == 0:
            return
        self._blocks.append(columns)
        self._pending += n
        self.rows += n
        if self._pending >= self.flush_rows:
            self.flush()

    def flush(self) -> None:
        """Hand the queued rows to the table writer."""
        if not self._blocks:
            return
        names = self.schema.names
        self.writer.append({name: np.concatenate([b[name] for b in self._blocks]) for name in names})
        self._blocks = []
        self._pending = 0


class RowBuffer:
    """One tuple per row, in schema column order, for one table of `shards` (`params.message_flush_rows` per
    batch)."""

    def __init__(self, shards: ShardWriter, stream: str, schema: pa.Schema, params: DecodeParams) -> None:
        self.writer = shards.table(stream, schema)
        bound_part_rows(self.writer, params)
        self.schema = schema
        self.flush_rows = params.message_flush_rows
        self.rows = 0
        self._rows: list[tuple[Any, ...]] = []

    def add(self, row: tuple[Any, ...]) -> None:
        """Queue one row."""
        self._rows.append(row)
        self.rows += 1
        if len(self._rows) >= self.flush_rows:
            self.flush()

    def flush(self) -> None:
        """Hand the queued rows to the table writer."""
        if not self._rows:
            return
        columns = list(zip(*self._rows, strict=True))
        self.writer.append(dict(zip(self.schema.names, columns, strict=True)))
        self._rows = []
