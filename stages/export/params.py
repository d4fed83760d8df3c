"""Parameters of the release export (`params.yaml: export`), loaded strictly.

Light on purpose: the stage declaration (`stages.export`) imports this module for the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.errors import ConfigError


@dataclass(frozen=True)
class ExportParams:
    """Every tunable of `octo export`.

    events_chunk_rows: HDF5 chunk length of the event datasets (the reference's 500,000).
    """

    events_chunk_rows: int = 500_000


def check_params(p: ExportParams) -> None:
    """A ConfigError naming the key for values the stage cannot use."""
    if p.events_chunk_rows <= 0:
        raise ConfigError(f"params.yaml: export.events_chunk_rows must be > 0, got {p.events_chunk_rows}")
