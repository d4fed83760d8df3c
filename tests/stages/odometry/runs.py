"""Helpers of the odometry tests: decode + clock-sync a simulated run, run the odometry stage."""

from __future__ import annotations

from pathlib import Path

from stages.clock_sync.config import ClockSyncParams
from stages.decode.params import DecodeParams
from stages.odometry.params import OdometryParams


def decode_and_sync(run: Path, work: Path) -> tuple[Path, Path]:
    """(decoded, synced) of a simulated run, with the stages' default parameters."""
    from stages.clock_sync.stage import run as clock_sync
    from stages.decode.stage import run as decode

    decoded, synced = work / "decoded", work / "synced"
    decode(DecodeParams(), {"bag": run / "bag", "rig": run / "rig", "metadata": None}, decoded)
    clock_sync(ClockSyncParams(), {"decoded": decoded, "rig": run / "rig", "truth": run / "truth"}, synced)
    return decoded, synced


def odometry(run: Path, decoded: Path, synced: Path, out: Path, params: OdometryParams,
             truth: bool = True) -> Path:
    """Run the odometry stage into `out`."""
    from stages.odometry.stage import run as odometry_run

    inputs = {"decoded": decoded, "synced": synced, "rig": run / "rig", "truth": run / "truth" if truth else None}
    assert odometry_run(params, inputs, out) == 0
    return out
