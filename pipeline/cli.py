"""The `octo` command line: one sub-command per built stage, plus `info`.

Project errors (`OctoError`) are printed as one clear message and exit with status 2, never a traceback.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import click

from pipeline.bags import BagReader, TopicStats
from pipeline.errors import BagTruncatedError, OctoError


def _format_rate(stats: TopicStats) -> str:
    span_s = (stats.last_ns - stats.first_ns) * 1e-9
    return f"{(stats.count - 1) / span_s:.2f}" if stats.count > 1 and span_s > 0 else "-"


def _format_bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def print_bag_info(path: Path) -> int:
    """Print topics, types, counts, rates, bytes and duration of a bag; returns the exit status."""
    with BagReader(path) as bag:
        damage: BagTruncatedError | None = None
        try:
            stats = bag.scan_topics()
        except BagTruncatedError as err:
            damage, stats = err, err.partial
    first = min((s.first_ns for s in stats.values()), default=0)
    last = max((s.last_ns for s in stats.values()), default=0)
    click.echo(f"bag:       {path}")
    click.echo(f"duration:  {(last - first) * 1e-9:.3f} s")
    click.echo(f"start:     {first} ns")
    click.echo(f"end:       {last} ns")
    click.echo(f"messages:  {sum(s.count for s in stats.values())}")
    click.echo(f"bytes:     {_format_bytes(sum(s.bytes for s in stats.values()))}")
    width = max((len(s.name) for s in stats.values()), default=5)
    type_width = max((len(s.msgtype) for s in stats.values()), default=4)
    click.echo(f"{'topic':<{width}}  {'type':<{type_width}}  {'count':>9}  {'rate_hz':>9}  {'bytes':>11}")
    for s in stats.values():
        click.echo(
            f"{s.name:<{width}}  {s.msgtype:<{type_width}}  {s.count:>9}  {_format_rate(s):>9}  "
            f"{_format_bytes(s.bytes):>11}"
        )
    if bag.schema_conflicts:
        for msgtype, diffs in bag.schema_conflicts.items():
            click.echo(f"note: the bag's {msgtype} differs from ours (the bag's is used): {'; '.join(diffs)}")
    if damage is not None:
        click.echo(f"error: {damage}", err=True)
        return 1
    return 0


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("-v", "--verbose", count=True, help="More log output (-v info, -vv debug).")
def octo(verbose: int) -> None:
    """OctoSense offline pipeline."""
    level = logging.WARNING - 10 * min(verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


@octo.command()
@click.argument("bag", type=click.Path(path_type=Path))
def info(bag: Path) -> None:
    """Print topics, message types, counts, rates, bytes per topic and duration of BAG.

    BAG is a rosbag2 directory (mcap or sqlite3), a .mcap file or a ROS 1 .bag file.
    """
    sys.exit(print_bag_info(bag))


@octo.command()
@click.option("--preset", type=click.Choice(["sync", "mini", "full"]), required=True, help="What to simulate.")
@click.option("--seed", type=int, required=True, help="Seed of the world, drive, clocks and noise.")
@click.option("--duration", type=float, default=None, help="Seconds to record (default: the preset's).")
@click.option("--faults", default="", help="Comma-separated faults to inject (see stages/simulate/faults.py).")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Output directory (replaced).")
def simulate(preset: str, seed: int, duration: float | None, faults: str, out: Path) -> None:
    """Simulate a rig recording: OUT/bag (ROS 2 MCAP), OUT/rig (rig bundle), OUT/truth (ground truth)."""
    from stages.simulate.faults import parse_faults
    from stages.simulate.presets import get_preset
    from stages.simulate.run import simulate as run_simulation

    try:
        chosen, fault_names = get_preset(preset, duration), parse_faults(faults)
    except ValueError as err:
        raise click.BadParameter(str(err)) from None
    counts = run_simulation(chosen, seed, fault_names, out)
    click.echo(f"wrote {out}: {sum(counts.values())} messages on {len(counts)} topics")


@octo.command()
@click.option("--bag", "bag", type=click.Path(path_type=Path), required=True,
              help="rosbag2 directory, .mcap, ROS 1 .bag, or Ouster .pcap.")
@click.option("--rig", "rig_dir", type=click.Path(path_type=Path), default=None,
              help="Rig bundle directory (rig.yaml): stream names, roles, Ouster metadata, DBC.")
@click.option("--metadata", "metadata_json", type=click.Path(path_type=Path), default=None,
              help="Ouster metadata JSON (default: the rig's, or the .json beside a .pcap).")
@click.option("--strict", is_flag=True, help="Exit 1 when the input is damaged (truncated, skipped messages...).")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Output shard directory (replaced).")
def decode(bag: Path, rig_dir: Path | None, metadata_json: Path | None, strict: bool, out: Path) -> None:
    """Decode a recording into device-clock shards, one directory per stream (see stages/decode/stage.py)."""
    from stages.decode.stage import run_decode

    sys.exit(run_decode(bag, out, rig_dir, metadata_json, strict))


@octo.command("clock-sync")
@click.option("--decoded", type=click.Path(path_type=Path), required=True, help="The decode stage's output.")
@click.option("--rig", "rig_dir", type=click.Path(path_type=Path), required=True, help="Rig bundle directory.")
@click.option("--params", "params_path", type=click.Path(path_type=Path), default=None,
              help="params.yaml whose `clock_sync` section overrides the defaults.")
@click.option("--strict", is_flag=True, help="Exit 1 when a sensor cannot be synced.")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Output shard directory (replaced).")
def clock_sync(decoded: Path, rig_dir: Path, params_path: Path | None, strict: bool, out: Path) -> None:
    """Fit every sensor clock to the main clock (coded PPS, Kalman + RTS) and put every stream on it."""
    from pipeline.config import load_section
    from stages.clock_sync.config import ClockSyncParams
    from stages.clock_sync.stage import run_clock_sync

    params = load_section(params_path, "clock_sync", ClockSyncParams) if params_path else ClockSyncParams()
    sys.exit(run_clock_sync(decoded, rig_dir, out, params, strict))


@octo.command()
@click.argument("stage", type=click.Choice(["decode", "clock-sync"]))
@click.option("--params", "params_path", type=click.Path(path_type=Path), default=Path("params.yaml"),
              show_default=True, help="params.yaml listing the sequences.")
@click.option("--data", "data_dir", type=click.Path(path_type=Path), default=Path("data"), show_default=True,
              help="Folder holding <sequence>/raw (bag/, rig/).")
@click.option("--scheduler", envvar="DASK_SCHEDULER_ADDRESS", default=None,
              help="dask scheduler address (default: $DASK_SCHEDULER_ADDRESS, else a local cluster).")
def batch(stage: str, params_path: Path, data_dir: Path, scheduler: str | None) -> None:
    """Run STAGE for every sequence of params.yaml in parallel on dask (same code and layout as dvc repro)."""
    from pipeline.batch import run_batch

    results = run_batch("decode" if stage == "decode" else "clock_sync", params_path, data_dir, scheduler)
    failed = 0
    for r in results:
        status = f"error: {r.error}" if r.error else f"exit {r.value}"
        failed += bool(r.error) or r.value != 0
        click.echo(f"{r.item.sequence_dir.name}: {status}")
    sys.exit(1 if failed else 0)


def main() -> None:
    """Console entry point."""
    try:
        octo.main(standalone_mode=False)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        sys.exit(130)
    except OctoError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
