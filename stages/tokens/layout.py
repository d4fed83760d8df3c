"""Names of the token-targets output, shared by the writer (`stage`) and the read API (`api`).

- `samples/shard_NNNNN/<modality>_codes.npy` float32: the FSQ values (5 per token, each in [-1, 1]) of the
  windows of windows-shard NNNNN, first axis = the window's `index` in that shard: frames (n, F, gh * gw, 5),
  tokens row-major over each frame's grid; IMU (n, n_chunks, 5).
- `samples/shard_NNNNN/<modality>_indices.npy` int32: the same tokens' code indices (n, F, gh * gw) / (n, n_chunks).
- manifest info of `samples`: per modality the tokenizer checkpoint's SHA-256, its preset config (grid, levels),
  and the windows output's manifest hash (the inputs).
"""

from __future__ import annotations

STAGE_NAME = "tokens"
SAMPLES_STREAM = "samples"


def array_name(modality: str, kind: str) -> str:
    """File name of a modality's `codes` or `indices` array within a shard directory."""
    return f"{modality}_{kind}.npy"
