"""Parameters of the token-targets stage (`params.yaml: tokens`), loaded strictly.

Light on purpose: the stage declaration (`stages.tokens`) imports this module for the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.errors import ConfigError

MODALITY_NAMES = ("rgb", "events", "lidar", "imu")


@dataclass(frozen=True)
class TokensParams:
    """Every tunable of `octo tokens`.

    modalities: the tokenizers applied (`<tokenizers>/<modality>` each); threads: torch CPU threads (0 = torch's
    default; the tokens are the same bytes whatever the number: each frame is encoded on its own).
    """

    modalities: tuple[str, ...] = field(default=MODALITY_NAMES, metadata={"cli": False})
    threads: int = 0


def check_params(p: TokensParams) -> None:
    """A ConfigError naming the key for values the stage cannot use."""
    bad = sorted(set(p.modalities) - set(MODALITY_NAMES))
    if bad or not p.modalities:
        raise ConfigError(f"params.yaml: tokens.modalities must be a non-empty list of {list(MODALITY_NAMES)}, "
                          f"got {list(p.modalities)}")
    if p.threads < 0:
        raise ConfigError(f"params.yaml: tokens.threads must be >= 0, got {p.threads}")
