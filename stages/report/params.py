"""Parameters of the report stage (`params.yaml: report`)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.errors import ConfigError


@dataclass(frozen=True)
class ReportParams:
    """report parameters.

    embed_max_mb: figures and videos up to this size (MiB) are embedded in the page as data URIs; larger ones
        are linked by their path relative to the page (they open only next to the sequence directory).
    title: the page title; "" gives ``OctoSense report: <sequence>``.
    """

    embed_max_mb: float = 20.0
    title: str = ""

    def __post_init__(self) -> None:
        if not self.embed_max_mb >= 0:
            raise ConfigError(
                f"report.embed_max_mb: {self.embed_max_mb!r} must be >= 0 (0 links every figure instead of "
                "embedding it)"
            )

    @property
    def embed_max_bytes(self) -> int:
        """`embed_max_mb` in bytes."""
        return int(self.embed_max_mb * (1 << 20))
