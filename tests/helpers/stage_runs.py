"""Running decode and clock_sync on a simulated run through their stage entry points (shared by the tests)."""

from __future__ import annotations

from pathlib import Path

from stages.clock_sync.config import ClockSyncParams
from stages.clock_sync.stage import run


def decode_run(run_dir: Path, out: Path) -> Path:
    """Decode a simulated run (bag/, rig/) into `out` with the default decode parameters."""
    from stages.decode.params import DecodeParams
    from stages.decode.stage import run as decode

    assert decode(DecodeParams(), {"bag": run_dir / "bag", "rig": run_dir / "rig", "metadata": None}, out) == 0
    return out


def clock_sync(decoded: Path, rig_or_run: Path, out: Path, params: ClockSyncParams | None = None,
               truth: Path | None = None) -> int:
    """The clock_sync stage on `decoded` with a rig bundle (a `rig/` directory, or a run holding one)."""
    rig = rig_or_run if (rig_or_run / "rig.yaml").is_file() else rig_or_run / "rig"
    return run(params or ClockSyncParams(), {"decoded": decoded, "rig": rig, "truth": truth}, out)
