"""Parameters of the embedding stage (`params.yaml: embed`), loaded strictly.

Light on purpose: the stage declaration (`stages.embed`) imports this module for the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from pipeline.errors import ConfigError


@dataclass(frozen=True)
class EmbedParams:
    """Every tunable of `octo embed`.

    steps_per_shard: embedded steps per `pooled` shard (bounded memory: one shard is held); threads: torch CPU
    threads, pinned by default because the last bits of the encoder's matrix products depend on the thread count
    (measured: 1 vs 2 threads differ by ~1e-7): one value gives the same bytes on every host and worker, 0 takes
    torch's default (faster on many cores, host-dependent last bits); device: where the encoder runs (`auto` = CUDA
    when available; a GPU's bytes are its own).
    """

    steps_per_shard: int = 256
    threads: int = 1
    device: Literal["auto", "cpu", "cuda"] = "auto"


def check_params(p: EmbedParams) -> None:
    """A ConfigError naming the key for values the stage cannot use."""
    if p.steps_per_shard <= 0 or p.threads < 0:
        raise ConfigError(f"params.yaml: embed.steps_per_shard must be > 0 and embed.threads >= 0, got "
                          f"{p.steps_per_shard}, {p.threads}")
