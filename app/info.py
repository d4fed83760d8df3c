"""`octo info BAG`: topics, message types, counts, rates, bytes and duration of a recording (a bag, or an Ouster
`.pcap`: UDP datagrams per destination port, classified as lidar / IMU / other packets by the metadata beside it)."""

from __future__ import annotations

from pathlib import Path

import click

from pipeline.bags import BagEmptyError, BagReader, TopicStats
from pipeline.errors import BagTruncatedError, OctoError
from stages.decode.codecs.ouster_pcap import PcapReadReport, metadata_beside, read_pcap_packets


def _format_rate(stats: TopicStats) -> str:
    span_s = (stats.last_ns - stats.first_ns) * 1e-9
    return f"{(stats.count - 1) / span_s:.2f}" if stats.count > 1 and span_s > 0 else "-"


def _format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def _pcap_kinds(path: Path) -> tuple[dict[int, str], str]:
    """Payload size -> packet kind from the Ouster metadata beside the pcap, and a line describing it."""
    from ouster.sdk import core

    try:
        meta = metadata_beside(path)
        info = core.SensorInfo(meta.read_text())
        pf = core.PacketFormat(info)
    except (OctoError, RuntimeError, ValueError) as err:
        return {}, f"(no usable Ouster metadata beside it: {err})"
    fmt = info.format
    line = (f"{meta.name}: {info.prod_line} sn {info.sn}, {fmt.pixels_per_column}x{fmt.columns_per_frame}, "
            f"udp_profile_lidar {fmt.udp_profile_lidar.name}, lidar packets {pf.lidar_packet_size} B, "
            f"IMU packets {pf.imu_packet_size} B")
    return {int(pf.lidar_packet_size): "lidar", int(pf.imu_packet_size): "imu"}, line


def print_pcap_info(path: Path) -> int:
    """Print what an Ouster pcap holds (per UDP port and packet kind); returns the exit status (1: damaged)."""
    report = PcapReadReport()
    stats: dict[tuple[int, str], TopicStats] = {}
    kinds, meta_line = _pcap_kinds(path)
    for t_ns, port, payload in read_pcap_packets(path, report=report):
        key = (port, kinds.get(len(payload), "other" if kinds else "-"))
        cur = stats.get(key)
        name = f"udp:{port}"
        stats[key] = (TopicStats(name, key[1], 1, len(payload), t_ns, t_ns) if cur is None else TopicStats(
            name, key[1], cur.count + 1, cur.bytes + len(payload), min(cur.first_ns, t_ns), max(cur.last_ns, t_ns)))
    first = min((s.first_ns for s in stats.values()), default=0)
    last = max((s.last_ns for s in stats.values()), default=0)
    click.echo(f"pcap:      {path}")
    click.echo(f"metadata:  {meta_line}")
    click.echo(f"records:   {report.records}")
    click.echo(f"duration:  {(last - first) * 1e-9:.3f} s")
    click.echo(f"datagrams: {sum(s.count for s in stats.values())}")
    click.echo(f"bytes:     {_format_bytes(sum(s.bytes for s in stats.values()))}")
    click.echo(f"{'port':<9}  {'packets':<7}  {'count':>9}  {'rate_hz':>9}  {'bytes':>11}")
    for (_, _), s in sorted(stats.items()):
        click.echo(f"{s.name:<9}  {s.msgtype:<7}  {s.count:>9}  {_format_rate(s):>9}  {_format_bytes(s.bytes):>11}")
    damage = report.damage()
    for line in damage:
        click.echo(f"error: {line}", err=True)
    return 1 if damage else 0


def print_bag_info(path: Path) -> int:
    """Print topics, types, counts, rates, bytes and duration of a bag (or an Ouster `.pcap`, `print_pcap_info`);
    returns the exit status."""
    if path.suffix == ".pcap":
        return print_pcap_info(path)
    try:
        return _print_bag_info(path)
    except BagEmptyError as err:
        click.echo(f"error: {err}", err=True)
        return 1


def _print_bag_info(path: Path) -> int:
    with BagReader(path) as bag:
        damage: BagTruncatedError | None = None
        try:
            stats = bag.scan_topics()
        except BagTruncatedError as err:
            damage, stats = err, err.partial
        unsupported = bag.unsupported
        listed = {} if bag.is_salvage else bag.topics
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
    for topic, reason in sorted(unsupported.items()):
        count = listed[topic].count if topic in listed else "?"
        click.echo(f"note: topic {topic} ({count} messages) is not decodable: {reason}")
    if bag.schema_conflicts:
        for msgtype, diffs in bag.schema_conflicts.items():
            click.echo(f"note: the bag's {msgtype} differs from ours (the bag's is used): {'; '.join(diffs)}")
    if damage is not None:
        click.echo(f"error: {damage}", err=True)
        return 1
    return 0
