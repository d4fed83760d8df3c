"""Read API of the embedding output (`stages.embed.layout`): the representation of every step of a sequence.

    table = steps_table("data/mini/embeddings")          # one row per step, embedded or with its reason
    t_ns, pooled = read_embeddings("data/mini/embeddings")  # (n,) int64 step times, (n, M, dim) float32
    for t_ns, pooled in iter_embeddings("data/mini/embeddings"):   # the same, one shard at a time
        ...
    modalities(embeddings)                                 # the M rows' modality names
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from pipeline.shards import ShardSet, open_shards
from stages.embed.layout import LATENCY_TABLE, POOLED_ARRAY, POOLED_STREAM, STAGE_NAME, STEPS_TABLE
from stages.windows.api import shard_dir

__all__ = ["iter_embeddings", "latency_table", "modalities", "open_embeddings", "read_embeddings", "steps_table"]

Embeddings = str | Path | ShardSet


def open_embeddings(embeddings: Embeddings) -> ShardSet:
    """A completed embedding output (a ShardError naming the reason otherwise)."""
    return embeddings if isinstance(embeddings, ShardSet) else open_shards(embeddings, stage=STAGE_NAME)


def steps_table(embeddings: Embeddings) -> pa.Table:
    """One row per step (`layout.STEPS_SCHEMA`), in time order."""
    return open_embeddings(embeddings).read_table(STEPS_TABLE)


def latency_table(embeddings: Embeddings) -> pa.Table:
    """Per encoder step, its wall time (`layout.LATENCY_SCHEMA`)."""
    return open_embeddings(embeddings).read_table(LATENCY_TABLE)


def modalities(embeddings: Embeddings) -> list[str]:
    """The modality of each row of a step's pooled array."""
    return list(open_embeddings(embeddings).streams[STEPS_TABLE]["info"]["modalities"])


def iter_embeddings(embeddings: Embeddings) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(t_ns (n,) int64, pooled (n, M, dim) float32) of the embedded steps, one shard at a time, in time order."""
    shards = open_embeddings(embeddings)
    table = steps_table(shards).filter(pc.field("embedded"))
    shard, t_ns = table.column("shard").to_numpy(), table.column("t_ns").to_numpy()
    for s in np.unique(shard):
        pooled = np.load(shards.file(POOLED_STREAM, f"{shard_dir(int(s))}/{POOLED_ARRAY}"))
        yield t_ns[shard == s].astype(np.int64), pooled


def read_embeddings(embeddings: Embeddings) -> tuple[np.ndarray, np.ndarray]:
    """Every embedded step at once: (t_ns (n,) int64, pooled (n, M, dim) float32)."""
    parts = list(iter_embeddings(embeddings))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
