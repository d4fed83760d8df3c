"""Read API of the token-targets output (`stages.tokens.layout`): the MAE's frozen targets per window.

    tokens = open_tokens("data/mini/tokens")
    codes, indices = window_tokens(tokens, "rgb", shard=0, index=3)   # (F, gh * gw, 5) float32, (F, gh * gw) int32
    tokenizer_hashes(tokens)                                          # {modality: checkpoint SHA-256}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipeline.shards import ShardSet, open_shards
from stages.tokens.layout import SAMPLES_STREAM, STAGE_NAME, array_name
from stages.windows.api import shard_dir

__all__ = ["TokenArrays", "open_tokens", "tokenizer_hashes", "window_tokens"]


def open_tokens(directory: str | Path) -> ShardSet:
    """A completed tokens output (a ShardError naming the reason otherwise)."""
    return open_shards(directory, stage=STAGE_NAME)


def tokenizer_hashes(tokens: ShardSet) -> dict[str, str]:
    """{modality: SHA-256 of the tokenizer checkpoint its tokens came from}."""
    return {m: t["sha256"] for m, t in tokens.streams[SAMPLES_STREAM]["info"]["tokenizers"].items()}


class TokenArrays:
    """Memory-mapped token arrays of one tokens output, opened on first use in the current process."""

    def __init__(self, tokens: ShardSet) -> None:
        self.tokens = tokens
        self._maps: dict[tuple[int, str], np.ndarray] = {}

    def get(self, modality: str, kind: str, shard: int, index: int) -> np.ndarray:
        """`codes` or `indices` of one window (a copy)."""
        key = (shard, array_name(modality, kind))
        if key not in self._maps:
            self._maps[key] = np.load(self.tokens.file(SAMPLES_STREAM, f"{shard_dir(shard)}/{key[1]}"), mmap_mode="r")
        return np.array(self._maps[key][index])

    def __getstate__(self) -> dict[str, Any]:
        return {"tokens": self.tokens, "_maps": {}}  # workers open their own maps


def window_tokens(tokens: ShardSet, modality: str, shard: int, index: int) -> tuple[np.ndarray, np.ndarray]:
    """(codes, indices) of the window at (`shard`, `index`) of the windows output the tokens were made from."""
    arrays = TokenArrays(tokens)
    return arrays.get(modality, "codes", shard, index), arrays.get(modality, "indices", shard, index)
