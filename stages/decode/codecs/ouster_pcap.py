"""Ouster `.pcap` recordings: a classic-libpcap UDP reader, and the metadata JSON that belongs beside one.

`read_pcap_packets` is our own reader of classic libpcap files (microsecond or nanosecond, either byte order;
Ethernet with VLAN tags, Linux cooked v1/v2 or raw IPv4 links) that reassembles IPv4 fragments: a 24,832-byte OS2
packet is 17 fragments at MTU 1500 off a NIC (the OS2 fixture itself is a loopback capture holding whole
24,874-byte frames). pcapng is rejected with a message saying how to convert it. It is kept beside ouster-sdk's
`ouster.sdk.pcap.PcapPacketSource` (importable since `more-itertools` is a dependency) because it gives the same
datagrams byte for byte (tests/stages/decode/test_pcap_reader.py: both fixtures, stale same-id fragments), also
recovers a datagram after a stale *last* fragment with its id (the SDK's drops it), keeps capture times, needs no
metadata to pick ports, is as fast (80 MB OS2 capture: ~70 ms vs ~85 ms) and reports what it could not read
(`PcapReadReport`: empty file, cut inside a record, snap-length cuts, lost or superseded fragments), where the
SDK's source stops silently.
The datagrams go to `stages.decode.codecs.ouster.OusterScanDecoder` (`iter_pcap_scans`).
"""

from __future__ import annotations

import io
import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.errors import OctoError
from schemas.units import NS_PER_S, NS_PER_US
from stages.decode.codecs.ouster import OusterMetadataError, OusterScan, OusterScanDecoder
from stages.decode.params import DecodeParams

log = logging.getLogger(__name__)

_DEFAULTS = DecodeParams()


class PcapError(OctoError):
    """A pcap file cannot be read (missing, not classic libpcap, unsupported link type)."""


_PCAP_MAGIC = {
    b"\xd4\xc3\xb2\xa1": ("<", NS_PER_US),  # little-endian, microseconds
    b"\xa1\xb2\xc3\xd4": (">", NS_PER_US),
    b"\x4d\x3c\xb2\xa1": ("<", 1),  # nanoseconds
    b"\xa1\xb2\x3c\x4d": (">", 1),
}
_LINK_ETHERNET, _LINK_RAW, _LINK_SLL, _LINK_IPV4, _LINK_SLL2 = 1, 101, 113, 228, 276
_ETH_IPV4, _ETH_VLAN = 0x0800, (0x8100, 0x88A8, 0x9100)


def _ipv4_of_frame(frame: bytes, linktype: int) -> bytes | None:
    """The IPv4 packet inside one link-layer frame, or None when it carries something else."""
    if linktype in (_LINK_RAW, _LINK_IPV4):
        return frame if frame[:1] and frame[0] >> 4 == 4 else None
    if linktype == _LINK_ETHERNET:
        off, ethertype = 14, int.from_bytes(frame[12:14], "big")
        while ethertype in _ETH_VLAN and len(frame) >= off + 4:
            ethertype, off = int.from_bytes(frame[off + 2:off + 4], "big"), off + 4
    elif linktype == _LINK_SLL:
        off, ethertype = 16, int.from_bytes(frame[14:16], "big")
    else:  # _LINK_SLL2
        off, ethertype = 20, int.from_bytes(frame[0:2], "big")
    return frame[off:] if ethertype == _ETH_IPV4 else None


_FragKey = tuple[bytes, bytes, int, int]


class _Reassembler:
    """IPv4 fragment reassembly keyed by (src, dst, protocol, identification).

    A datagram still incomplete `timeout_ns` of capture time after its first fragment is abandoned, and so are
    the oldest ones beyond `max_pending`.
    """

    def __init__(self, timeout_ns: int, max_pending: int) -> None:
        self.timeout_ns = timeout_ns
        self.max_pending = max_pending
        # key -> [capture time of the first fragment, datagram length once known, {offset: bytes} in arrival order]
        self.pending: dict[_FragKey, list[Any]] = {}
        self.abandoned = 0
        self.superseded = 0  # fragments of an earlier datagram with the same id, replaced by newer ones
        self._next_expiry_ns: int | None = None  # capture time of the next sweep for timed-out datagrams

    def add(self, key: _FragKey, t_ns: int, offset: int, more: bool,
            payload: bytes) -> bytes | None:
        """Add one fragment; the reassembled datagram when it completes one, else None.

        A stale fragment of an earlier datagram with the same IPv4 id (ids wrap every 65536 datagrams; a lost
        fragment leaves the rest of its datagram behind) must not spoil the next one: a held datagram older than
        the timeout is abandoned; a fragment at an offset already held replaces it (the newer wins); a last
        fragment replaces a held end that disagrees with it (and drops held parts past its end); a complete
        datagram whose UDP length disagrees with its size drops the older of its first and last fragment and
        waits for the right one.
        """
        entry = self.pending.get(key)
        if entry is None or t_ns - entry[0] > self.timeout_ns:
            if entry is not None:
                self.abandoned += 1
            entry = [t_ns, None, {}]
            self.pending[key] = entry
        parts: dict[int, bytes] = entry[2]
        end = offset + len(payload)
        if offset in parts:
            del parts[offset]  # re-inserted last: arrival order is kept
            self.superseded += 1
        if not more:
            if entry[1] is not None and entry[1] != end:
                past = [off for off, data in parts.items() if off + len(data) > end]
                for off in past:
                    del parts[off]
                self.superseded += len(past)
            entry[1] = end
        elif entry[1] is not None and end > entry[1]:  # the held end belongs to an earlier (shorter) datagram
            ends = [off for off, data in parts.items() if off + len(data) == entry[1]]
            for off in ends:
                del parts[off]
            self.superseded += len(ends)
            entry[1] = None
        parts[offset] = payload
        total = entry[1]
        if total is not None:
            covered = 0
            for off in sorted(parts):
                if off > covered:
                    break
                covered = max(covered, off + len(parts[off]))
            if covered >= total:
                out = bytearray(total)
                for off, data in parts.items():
                    out[off:off + len(data)] = data[:max(0, total - off)]
                udp_len = int.from_bytes(out[4:6], "big")
                if udp_len < 8 or udp_len == total:
                    del self.pending[key]
                    return bytes(out)
                order = list(parts)
                last = next(off for off in order if off + len(parts[off]) == total)
                stale = min(order.index(0), order.index(last))
                del parts[order[stale]]
                self.superseded += 1
                if order[stale] == last:
                    entry[1] = None
        if self._next_expiry_ns is None or t_ns >= self._next_expiry_ns or len(self.pending) > self.max_pending:
            self._expire(t_ns)
            self._next_expiry_ns = t_ns + max(1, self.timeout_ns // 8)
        return None

    def _expire(self, t_ns: int) -> None:
        stale = {k for k, v in self.pending.items() if t_ns - v[0] > self.timeout_ns}
        excess = len(self.pending) - len(stale) - self.max_pending
        if excess > 0:  # oldest first: dicts keep insertion order
            stale.update([k for k in self.pending if k not in stale][:excess])
        for k in stale:
            del self.pending[k]
        self.abandoned += len(stale)


@dataclass
class PcapReadReport:
    """What one pass over a pcap found: records, damage (cut inside a record, snap-length cuts, fragments
    never completed), and whether the file was empty. Filled while `read_pcap_packets` iterates."""

    path: str = ""
    file_bytes: int = 0
    records: int = 0
    datagrams: int = 0  # UDP datagrams yielded (after the port filter)
    not_udp_ipv4: int = 0
    other_ports: int = 0
    snaplen_cut: int = 0
    fragments_abandoned: int = 0  # incomplete fragmented datagrams (timed out, or still pending at the end)
    fragments_superseded: int = 0  # stale fragments (earlier datagram, same IPv4 id) replaced by newer ones
    cut_at_offset: int | None = None  # byte offset of the record the file ends inside, if it does
    cut_record: int | None = None  # its record number (0-based)
    cut_bytes: tuple[int, int] | None = None  # (bytes present, bytes the record header announces)

    @property
    def empty(self) -> bool:
        """The file has no bytes at all."""
        return self.file_bytes == 0

    def damage(self) -> list[str]:
        """One line per kind of damage (empty file, no records, cut record, snap-length cuts, lost fragments)."""
        lines = []
        if self.empty:
            return [f"{self.path}: the pcap file is empty (0 bytes): no packets to decode"]
        if self.records == 0 and self.cut_at_offset is None:
            lines.append(f"{self.path}: the pcap has a header but no packet records")
        if self.cut_at_offset is not None:
            got, want = self.cut_bytes or (0, 0)
            lines.append(f"{self.path}: pcap truncated inside record {self.cut_record} at byte offset "
                         f"{self.cut_at_offset} ({got} of {want} bytes present); {self.records} complete records "
                         "read before it")
        if self.snaplen_cut:
            lines.append(f"{self.path}: {self.snaplen_cut} record(s) cut by the capture's snap length")
        if self.fragments_abandoned:
            lines.append(f"{self.path}: {self.fragments_abandoned} fragmented IPv4 datagram(s) never completed")
        if self.fragments_superseded:
            lines.append(f"{self.path}: {self.fragments_superseded} stale IPv4 fragment(s) of an earlier datagram "
                         "with the same id replaced by the next datagram's (the earlier datagram is lost)")
        return lines


def read_pcap_packets(
    pcap_path: str | Path,
    lidar_port: int | None = None,
    imu_port: int | None = None,
    fragment_timeout_ns: int = _DEFAULTS.pcap_fragment_timeout_ns,
    max_pending_datagrams: int = _DEFAULTS.pcap_max_pending_datagrams,
    report: PcapReadReport | None = None,
) -> Iterator[tuple[int, int, bytes]]:
    """Yield `(t_capture_ns, udp_dst_port, payload)` per UDP/IPv4 datagram of a classic pcap, in file order.

    Fragmented datagrams are reassembled and yielded at the capture time of the fragment that completed them;
    one still incomplete `fragment_timeout_ns` (capture time) after its first fragment, or beyond the
    `max_pending_datagrams` oldest incomplete ones, is abandoned (counted in a warning). Defaults: `DecodeParams`.
    With `lidar_port` and/or `imu_port` given, only datagrams to those destination ports are yielded.
    A datagram cut by the capture's snap length is yielded with the bytes captured (the decoder then counts
    it as malformed). A file that ends inside a record stops the iteration with a warning. `report` (optional)
    is filled with the counts and damage found; an empty (0-byte) file yields nothing and is marked `empty`
    there (without a report it is a `PcapError` saying "empty").
    """
    path = Path(pcap_path)
    rep = report if report is not None else PcapReadReport()
    rep.path = str(path)
    ports = {p for p in (lidar_port, imu_port) if p is not None}
    if not path.is_file():
        raise PcapError(f"{path}: pcap file not found; pass the path of an Ouster .pcap recording.")
    rep.file_bytes = path.stat().st_size
    if rep.empty:
        if report is None:
            raise PcapError(f"{path}: the pcap file is empty (0 bytes); pass a recording with packets.")
        log.warning("%s: the pcap file is empty (0 bytes)", path)
        return
    with path.open("rb") as f:
        reader = io.BufferedReader(f, buffer_size=1 << 20)
        head = reader.read(24)
        if head[:4] == b"\x0a\x0d\x0d\x0a":
            raise PcapError(
                f"{path}: pcapng is not supported; convert it with `editcap -F pcap in.pcapng out.pcap`."
            )
        if len(head) < 24 or head[:4] not in _PCAP_MAGIC:
            raise PcapError(
                f"{path}: not a classic libpcap file (magic {head[:4].hex()}); expected an Ouster .pcap."
            )
        endian, frac_ns = _PCAP_MAGIC[head[:4]]
        linktype = struct.unpack(endian + "I", head[20:24])[0] & 0x0FFFFFFF
        if linktype not in (_LINK_ETHERNET, _LINK_RAW, _LINK_SLL, _LINK_IPV4, _LINK_SLL2):
            raise PcapError(
                f"{path}: pcap link type {linktype} is not supported (Ethernet, Linux cooked or raw IPv4)."
            )
        rec = struct.Struct(endian + "IIII")
        frags = _Reassembler(fragment_timeout_ns, max_pending_datagrams)
        n_records = n_truncated = n_other = 0
        offset = 24
        while True:
            hdr = reader.read(16)
            if not hdr:
                break
            if len(hdr) < 16:
                log.warning("%s: file ends inside a record header after %d records", path, n_records)
                rep.cut_at_offset, rep.cut_record, rep.cut_bytes = offset, n_records, (len(hdr), 16)
                break
            sec, frac, incl, orig = rec.unpack(hdr)
            frame = reader.read(incl)
            if len(frame) < incl:
                log.warning("%s: file ends inside record %d (%d of %d bytes)",
                            path, n_records, len(frame), incl)
                rep.cut_at_offset, rep.cut_record, rep.cut_bytes = offset, n_records, (16 + len(frame), 16 + incl)
                break
            offset += 16 + incl
            n_records += 1
            rep.records = n_records
            n_truncated += incl < orig
            t_ns = sec * NS_PER_S + frac * frac_ns
            ip = _ipv4_of_frame(frame, linktype)
            if ip is None or len(ip) < 20 or ip[9] != 17:
                n_other += 1
                continue
            ihl = (ip[0] & 0x0F) * 4
            total_len = int.from_bytes(ip[2:4], "big") or len(ip)  # 0 in captures with segmentation offload
            body = ip[ihl:max(ihl, min(len(ip), total_len))]
            flags_frag = int.from_bytes(ip[6:8], "big")
            more, offset = bool(flags_frag & 0x2000), (flags_frag & 0x1FFF) * 8
            if more or offset:
                key = (ip[12:16], ip[16:20], ip[9], int.from_bytes(ip[4:6], "big"))
                datagram = frags.add(key, t_ns, offset, more, body)
                if datagram is None:
                    continue
            else:
                datagram = body
            if len(datagram) < 8:
                n_other += 1
                continue
            dst_port = int.from_bytes(datagram[2:4], "big")
            if ports and dst_port not in ports:
                rep.other_ports += 1
                continue
            rep.datagrams += 1
            udp_len = int.from_bytes(datagram[4:6], "big")
            yield t_ns, dst_port, datagram[8:max(8, udp_len)] if udp_len >= 8 else datagram[8:]
    lost = frags.abandoned + len(frags.pending)
    rep.snaplen_cut, rep.fragments_abandoned, rep.not_udp_ipv4 = n_truncated, lost, n_other
    rep.fragments_superseded = frags.superseded
    if n_truncated or lost:
        log.warning("%s: %d records cut by the snap length, %d fragmented datagrams never completed",
                    path, n_truncated, lost)
    log.debug("%s: %d records, %d not UDP/IPv4", path, n_records, n_other)


def metadata_beside(pcap_path: str | Path) -> Path:
    """The Ouster metadata JSON next to a pcap: `<stem>.json`, else the only `.json` in its folder."""
    path = Path(pcap_path)
    same_stem = path.with_suffix(".json")
    if same_stem.is_file():
        return same_stem
    found = sorted(path.parent.glob("*.json"))
    if len(found) != 1:
        raise OusterMetadataError(
            f"{path}: expected {same_stem.name} or exactly one .json beside it, found "
            f"{[p.name for p in found]}; pass the sensor's metadata JSON with --metadata."
        )
    return found[0]


def iter_pcap_scans(
    pcap_path: str | Path,
    decoder: OusterScanDecoder,
    lidar_port: int | None = None,
    imu_port: int | None = None,
) -> Iterator[OusterScan]:
    """Decode a pcap with `decoder`; packet index = ordinal of the datagram among those read.

    Ports default to the metadata's `udp_port_lidar`/`udp_port_imu` where it has them, else every UDP datagram
    is offered to the decoder (which counts what is neither lidar nor IMU as malformed).
    """
    cfg = decoder.info.config
    if lidar_port is None and imu_port is None:
        lidar_port, imu_port = cfg.udp_port_lidar, cfg.udp_port_imu
    for index, (_t_ns, _port, payload) in enumerate(read_pcap_packets(pcap_path, lidar_port, imu_port)):
        yield from decoder.add_packet(payload, index)
    yield from decoder.finish()

