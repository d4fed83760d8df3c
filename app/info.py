"""`octo info BAG`: topics, message types, counts, rates, bytes and duration of a recording."""

from __future__ import annotations

from pathlib import Path

import click

from pipeline.bags import BagReader, TopicStats
from pipeline.errors import BagTruncatedError


def _format_rate(stats: TopicStats) -> str:
    span_s = (stats.last_ns - stats.first_ns) * 1e-9
    return f"{(stats.count - 1) / span_s:.2f}" if stats.count > 1 and span_s > 0 else "-"


def _format_bytes(n: float) -> str:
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
