"""Running decode, clock_sync and odometry on a simulated run through their stage entry points (shared by the tests)."""

from __future__ import annotations

from pathlib import Path

from stages.clock_sync.config import ClockSyncParams
from stages.clock_sync.stage import run
from stages.odometry.params import OdometryParams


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


def decode_and_sync(run_dir: Path, work: Path) -> tuple[Path, Path]:
    """(decoded, synced) of a simulated run under `work`, with the stages' default parameters and its truth."""
    decoded = decode_run(run_dir, work / "decoded")
    assert clock_sync(decoded, run_dir, work / "synced", truth=run_dir / "truth") == 0
    return decoded, work / "synced"


def odometry(run_dir: Path, decoded: Path, synced: Path, out: Path, params: OdometryParams,
             truth: bool = True) -> Path:
    """Run the odometry stage on a simulated run into `out` (scored against its truth when `truth`)."""
    from stages.odometry.stage import run as odometry_run

    inputs = {"decoded": decoded, "synced": synced, "rig": run_dir / "rig",
              "truth": run_dir / "truth" if truth else None}
    assert odometry_run(params, inputs, out) == 0
    return out
