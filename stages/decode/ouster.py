"""Ouster LiDAR packets -> staggered scans, with every packet accounted for; and a classic-pcap UDP reader.

Packets come either from a bag (`ouster_sensor_msgs/msg/PacketMsg.buf`, lidar and IMU packets on their own
topics or mixed) or from an Ouster `.pcap` (`read_pcap_packets`). `OusterScanDecoder` wraps ouster-sdk 1.0.1
core (`SensorInfo`, `PacketFormat`, `FrameBatcher`, `LidarFrame`) and classifies each packet by size:

- lidar packet (`PacketFormat.lidar_packet_size`): checked against the metadata, then batched;
- IMU packet (`PacketFormat.imu_packet_size`): counted and decoded into `imu_table()`;
- anything else: malformed, counted with its index and size, never decoded.

What ouster-sdk 1.0.1 does on its own, measured on the fixtures, and what this module adds:

- `FrameBatcher.batch` does NOT compare a packet's `init_id`/`prod_sn` with the metadata; it only starts a new
  frame when the `init_id` changes from one packet to the next. ouster-sdk's packet sources skip such packets
  (`LidarPacket.validate` -> `PacketValidationFailure.ID`, unless `soft_id_check`). We check both fields from
  the packet header ourselves (only where the metadata has a non-zero value, as `validate` does) and by
  default skip mismatching packets like the SDK's sources do: metadata from another sensor session can have a
  different lidar mode or calibration, so decoding them would produce wrong geometry. They are counted, with
  the first index and the ids seen; `soft_id_check=True` decodes them anyway.
- `batch` returns True only when a packet of a LATER frame arrives, and holds up to
  `get_max_cache_size()` (4) packets of the new frame back to reorder late packets. The stream's last frame,
  and packets still in that cache, are never returned; `finish()` re-batches our own copy of the packets
  that are not yet in an emitted scan.
- A packet of an already-emitted frame is dropped by the SDK; we count it as late. A frame id that goes
  backwards beyond that (sensor restart, concatenated recordings) makes the SDK drop every packet until the
  old id is reached again (up to 32768 frames); we detect it, flush, and restart the batcher.
- `FrameBatcher.dropped_packets()` stays 0 when packets are missing; we count missing packets per scan from
  the column headers (a packet-sized block of the column window whose timestamps and status are all 0).
  Missing packets before the first received packet of the stream's first scan, and after the last one of the
  stream's last scan, are the recording's edges, counted as `edge_missing_packets`, not as dropped.

pcap: `ouster.sdk.pcap` does not import here (it needs `more_itertools`, absent because ouster-sdk is
installed with --no-deps, see pyproject.toml), so `read_pcap_packets` is our own reader of classic libpcap
files (microsecond or nanosecond, either byte order; Ethernet with VLAN tags, Linux cooked v1/v2 or raw IPv4
links) that reassembles IPv4 fragments: a 24,832-byte OS2 packet is 17 fragments at MTU 1500 off a NIC (the
OS2 fixture itself is a loopback capture holding whole 24,874-byte frames). pcapng is rejected with a message
saying how to convert it.
"""

from __future__ import annotations

import collections
import io
import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from ouster.sdk import core
from ouster.sdk.core import ChanField

from pipeline.errors import OctoError

log = logging.getLogger(__name__)

MAX_RECORDED_INDICES = 1000  # per list in OusterDecodeStats; the counters keep counting past it
STANDARD_GRAVITY_MPS2 = 9.80665  # ouster-sdk's ImuPacket.accel() uses the same factor
_RECENT_EMITTED = 8  # emitted frame ids remembered to tell late packets from a frame-id restart


class OusterMetadataError(OctoError):
    """The Ouster metadata JSON cannot be parsed, or describes a packet profile we do not decode."""


class PcapError(OctoError):
    """A pcap file cannot be read (missing, not classic libpcap, unsupported link type)."""


@dataclass(frozen=True, eq=False)
class OusterScan:
    """One LiDAR frame in STAGGERED column order (column = one firing time; see `core.destagger`).

    Pixel arrays are (H, W): `range_mm` uint32 (0 = no return), `signal` uint16, `reflectivity` uint8 (as
    ouster-sdk gives it for the profile), `nir` uint16. Column arrays are (W,): `t_dev_ns` int64 sensor-clock
    time, `status` uint32 (bit 0 = valid; 0 for missing columns), `measurement_id` uint16.
    `complete` is ouster-sdk's `LidarFrame.complete()` (every column of the column window valid);
    `n_missing_packets` counts packet-sized blocks of the window that never arrived; `packet_indices` (P,)
    int64 are the `index` values of the packets that went into this scan, in arrival order.
    """

    frame_id: int
    range_mm: np.ndarray
    signal: np.ndarray
    reflectivity: np.ndarray
    nir: np.ndarray
    t_dev_ns: np.ndarray
    status: np.ndarray
    measurement_id: np.ndarray
    complete: bool
    n_valid_columns: int
    n_missing_packets: int
    packet_indices: np.ndarray


@dataclass
class OusterDecodeStats:
    """Counts over every packet given to one decoder. Index lists keep the first MAX_RECORDED_INDICES."""

    packets: int = 0
    lidar_packets: int = 0  # right size and accepted for batching
    imu_packets: int = 0
    malformed_packets: int = 0  # neither lidar nor IMU packet size
    malformed_indices: list[int] = field(default_factory=list)
    malformed_sizes: dict[int, int] = field(default_factory=dict)  # payload bytes -> count
    init_id_mismatch_packets: int = 0
    init_id_mismatch_first_index: int | None = None
    init_id_mismatch_values: dict[int, int] = field(default_factory=dict)  # init_id seen -> count
    prod_sn_mismatch_packets: int = 0
    prod_sn_mismatch_first_index: int | None = None
    mismatched_packets_decoded: bool = False  # True with soft_id_check: mismatching packets were batched
    late_packets: int = 0  # packet of a frame already emitted (ouster-sdk drops it)
    frame_id_restarts: int = 0  # frame id jumped backwards: batcher flushed and restarted
    dropped_packets: int = 0  # missing packet blocks inside the stream
    edge_missing_packets: int = 0  # missing blocks before the stream's first / after its last packet
    scans: int = 0
    complete_scans: int = 0
    incomplete_scans: int = 0
    incomplete_frame_ids: list[int] = field(default_factory=list)
    imu_packets_not_decoded: int = 0  # IMU profile other than LEGACY: counted only


def _record(values: list[int], value: int) -> None:
    if len(values) < MAX_RECORDED_INDICES:
        values.append(value)


def _as_u8(buf: bytes | bytearray | memoryview | np.ndarray, index: int) -> np.ndarray:
    if isinstance(buf, np.ndarray):
        if buf.dtype != np.uint8 or buf.ndim != 1:
            raise TypeError(f"Ouster packet {index}: expected a 1-D uint8 array, got {buf.dtype} {buf.shape}")
        return buf
    return np.frombuffer(buf, dtype=np.uint8)


class OusterScanDecoder:
    """Feed packets in arrival order with `add_packet`; completed scans come back as they finish.

    Args:
        metadata_json: the sensor's metadata JSON text (the bag's `/ouster/metadata`, or the `.json` beside a
            pcap). Its `initialization_id` / serial are compared with every lidar packet.
        soft_id_check: decode packets whose init_id / prod_sn differ from the metadata (they are counted
            either way). Default False skips them, as ouster-sdk's packet sources do.
    """

    def __init__(self, metadata_json: str, soft_id_check: bool = False) -> None:
        try:
            self.info = core.SensorInfo(metadata_json)
        except Exception as e:  # ouster-sdk raises RuntimeError/ValueError subtypes with its own text
            raise OusterMetadataError(
                f"Ouster metadata JSON could not be parsed by ouster-sdk: {e}. Pass the sensor's own "
                "metadata JSON (bag topic /ouster/metadata, or the .json written beside the pcap)."
            ) from e
        self.pf = core.PacketFormat(self.info)
        self.soft_id_check = soft_id_check
        self.stats = OusterDecodeStats()
        fields = set(core.LidarFrame(self.info).fields)
        missing = {ChanField.RANGE, ChanField.SIGNAL, ChanField.REFLECTIVITY, ChanField.NEAR_IR} - fields
        if missing:
            raise OusterMetadataError(
                f"Ouster lidar profile {self.info.format.udp_profile_lidar} has no {sorted(missing)} field; "
                "this decoder needs RANGE, SIGNAL, REFLECTIVITY and NEAR_IR (profiles LEGACY or "
                "RNG19_RFL8_SIG16_NIR16[_DUAL]). Reconfigure the sensor's udp_profile_lidar."
            )
        self._lidar_size = self.pf.lidar_packet_size
        self._imu_size = self.pf.imu_packet_size
        self._expect_init_id = int(self.info.init_id)
        self._expect_sn = int(self.info.sn)
        self._frame_modulo = int(self.pf.max_frame_id) + 1
        self._decode_imu = self.info.format.udp_profile_imu == core.UDPProfileIMU.LEGACY
        self._in_window, self._block_cols = self._window_blocks()
        self._packet = core.LidarPacket(self.pf)
        self._packet_view = np.asarray(self._packet.buf)
        self._imu_rows: list[tuple[int, int, int, int, float, float, float, float, float, float]] = []
        self._batcher: core.FrameBatcher
        self._frame: core.LidarFrame
        self._pending: list[tuple[int, int, bytes]]  # (frame_id, index, payload) not yet in a scan
        self._emitted: collections.deque[int]  # recently emitted frame ids
        self._newest_fid: int | None
        self._first_in_stream: bool
        self._reset_stream()

    # ------------------------------------------------------------------ public
    def add_packet(self, buf: bytes | bytearray | memoryview | np.ndarray, index: int) -> list[OusterScan]:
        """Classify one UDP payload (`index`: the caller's packet number, for stats); return done scans."""
        data = _as_u8(buf, index)
        st = self.stats
        st.packets += 1
        n = data.shape[0]
        if n == self._imu_size:
            self._add_imu(data, index)
            return []
        if n != self._lidar_size:
            st.malformed_packets += 1
            _record(st.malformed_indices, index)
            st.malformed_sizes[n] = st.malformed_sizes.get(n, 0) + 1
            if st.malformed_packets == 1:
                log.warning(
                    "Ouster packet %d has %d bytes, neither lidar (%d) nor IMU (%d) size: malformed",
                    index, n, self._lidar_size, self._imu_size,
                )
            return []
        if not self._id_ok(data, index):
            return []
        fid = int(self.pf.frame_id(data))
        out: list[OusterScan] = []
        if self._newest_fid is not None:
            d = (fid - self._newest_fid) % self._frame_modulo
            if 0 < d < self._frame_modulo // 2:
                self._newest_fid = fid
            elif d != 0 and not any(p[0] == fid for p in self._pending):
                if fid in self._emitted:
                    st.late_packets += 1
                    return []
                log.warning(
                    "Ouster frame id went back from %d to %d at packet %d: flushing, restarting the batcher",
                    self._newest_fid, fid, index,
                )
                st.frame_id_restarts += 1
                out = self.finish()
                self._newest_fid = fid
        else:
            self._newest_fid = fid
        st.lidar_packets += 1
        self._pending.append((fid, index, buf if isinstance(buf, bytes) else data.tobytes()))
        self._packet_view[:] = data
        if self._batcher.batch(self._packet, self._frame):
            out.append(self._emit_batched(self._frame, exclude_last=True, last_in_stream=False))
            self._frame = core.LidarFrame(self.info)
        return out

    def finish(self) -> list[OusterScan]:
        """Return the scans still held (last frame, packets in ouster-sdk's reorder cache); reset the stream.

        The decoder can be fed again afterwards; the next packet starts a new stream (its first scan's leading
        missing packets count as edge, not dropped).
        """
        groups: dict[int, list[tuple[int, int, bytes]]] = {}
        for entry in self._pending:
            groups.setdefault(entry[0], []).append(entry)
        out: list[OusterScan] = []
        last_group = len(groups) - 1
        for g, entries in enumerate(groups.values()):
            batcher = core.FrameBatcher(self.info)
            frame = core.LidarFrame(self.info)
            self._pending = []
            for entry in entries:
                self._pending.append(entry)
                self._packet_view[:] = np.frombuffer(entry[2], dtype=np.uint8)
                if batcher.batch(self._packet, frame):  # only on an init_id change (soft_id_check)
                    out.append(self._emit_batched(frame, exclude_last=True, last_in_stream=False))
                    frame = core.LidarFrame(self.info)
            out.append(self._emit_batched(frame, exclude_last=False, last_in_stream=g == last_group))
        self._reset_stream()
        return out

    def imu_table(self) -> dict[str, np.ndarray]:
        """IMU samples so far, one row per IMU packet.

        `index` (N,) int64; `t_dev_ns`, `accel_t_dev_ns`, `gyro_t_dev_ns`, `sys_t_dev_ns` (N,) int64 sensor
        clock (`t_dev_ns` = gyro time, as `ImuPacket.timestamp()`); `accel_mps2`, `gyro_radps` (N, 3) float64
        in the sensor's IMU frame (the packet's g and deg/s converted to SI).
        """
        rows = self._imu_rows
        ints = np.array([r[:4] for r in rows], dtype=np.int64).reshape(-1, 4)
        flo = np.array([r[4:] for r in rows], dtype=np.float64).reshape(-1, 6)
        return {
            "index": ints[:, 0].copy(),
            "t_dev_ns": ints[:, 3].copy(),
            "sys_t_dev_ns": ints[:, 1].copy(),
            "accel_t_dev_ns": ints[:, 2].copy(),
            "gyro_t_dev_ns": ints[:, 3].copy(),
            "accel_mps2": flo[:, :3] * STANDARD_GRAVITY_MPS2,
            "gyro_radps": np.deg2rad(flo[:, 3:]),
        }

    # ----------------------------------------------------------------- private
    def _reset_stream(self) -> None:
        self._batcher = core.FrameBatcher(self.info)
        self._frame = core.LidarFrame(self.info)
        self._pending = []
        self._emitted = collections.deque(maxlen=_RECENT_EMITTED)
        self._newest_fid = None
        self._first_in_stream = True

    def _window_blocks(self) -> tuple[np.ndarray, np.ndarray]:
        """(W,) bool: column in the column window; (B, cpp) int: columns of each packet block overlapping
        the window, blocks in firing order starting at the window's first column."""
        w = int(self.info.format.columns_per_frame)
        cpp = int(self.pf.columns_per_packet)
        start, end = (int(c) for c in self.info.format.column_window)
        cols = np.arange(w)
        in_window = (cols >= start) & (cols <= end) if start <= end else (cols >= start) | (cols <= end)
        n_blocks = w // cpp
        order = [(start // cpp + k) % n_blocks for k in range(n_blocks)]
        blocks = [cols[b * cpp:(b + 1) * cpp] for b in order if in_window[b * cpp:(b + 1) * cpp].any()]
        return in_window, np.array(blocks, dtype=np.intp)

    def _id_ok(self, data: np.ndarray, index: int) -> bool:
        st = self.stats
        ok = True
        if self._expect_init_id:
            pid = int(self.pf.init_id(data))
            if pid != self._expect_init_id:
                ok = False
                st.init_id_mismatch_packets += 1
                st.init_id_mismatch_values[pid] = st.init_id_mismatch_values.get(pid, 0) + 1
                if st.init_id_mismatch_first_index is None:
                    st.init_id_mismatch_first_index = index
                    log.warning(
                        "Ouster packet %d has init_id %d, metadata says %d: %s",
                        index, pid, self._expect_init_id,
                        "decoding anyway (soft_id_check)" if self.soft_id_check else "skipping such packets",
                    )
        if self._expect_sn:
            sn = int(self.pf.prod_sn(data))
            if sn != self._expect_sn:
                ok = False
                st.prod_sn_mismatch_packets += 1
                if st.prod_sn_mismatch_first_index is None:
                    st.prod_sn_mismatch_first_index = index
                    log.warning("Ouster packet %d has serial %d, metadata says %d",
                                index, sn, self._expect_sn)
        if not ok and self.soft_id_check:
            st.mismatched_packets_decoded = True
            return True
        return ok

    def _add_imu(self, data: np.ndarray, index: int) -> None:
        self.stats.imu_packets += 1
        if not self._decode_imu:
            self.stats.imu_packets_not_decoded += 1
            return
        pf = self.pf
        self._imu_rows.append((
            index, int(pf.imu_sys_ts(data)), int(pf.imu_accel_ts(data)), int(pf.imu_gyro_ts(data)),
            float(pf.imu_la_x(data)), float(pf.imu_la_y(data)), float(pf.imu_la_z(data)),
            float(pf.imu_av_x(data)), float(pf.imu_av_y(data)), float(pf.imu_av_z(data)),
        ))

    def _emit_batched(self, frame: core.LidarFrame, exclude_last: bool, last_in_stream: bool) -> OusterScan:
        """Turn a batched frame into an OusterScan; claim its packets from `_pending`.

        `exclude_last`: the packet just batched triggered the emission, so it belongs to the next frame.
        """
        fid = int(frame.frame_id)
        limit = len(self._pending) - 1 if exclude_last else len(self._pending)
        mine = [p[1] for i, p in enumerate(self._pending) if i < limit and p[0] == fid]
        self._pending = [p for i, p in enumerate(self._pending) if i >= limit or p[0] != fid]
        self._emitted.append(fid)
        status = np.array(frame.status, dtype=np.uint32)
        t_dev = np.array(frame.timestamp, dtype=np.int64)
        missing, leading, trailing = self._missing_blocks(t_dev, status)
        edge = (leading if self._first_in_stream else 0) + (trailing if last_in_stream else 0)
        self._first_in_stream = False
        scan = OusterScan(
            frame_id=fid,
            range_mm=np.array(frame.field(ChanField.RANGE), dtype=np.uint32),
            signal=np.array(frame.field(ChanField.SIGNAL)),
            reflectivity=np.array(frame.field(ChanField.REFLECTIVITY)),
            nir=np.array(frame.field(ChanField.NEAR_IR)),
            t_dev_ns=t_dev,
            status=status,
            measurement_id=np.array(frame.measurement_id),
            complete=bool(frame.complete()),
            n_valid_columns=int(np.count_nonzero((status & 1).astype(bool) & self._in_window)),
            n_missing_packets=missing,
            packet_indices=np.array(mine, dtype=np.int64),
        )
        st = self.stats
        st.scans += 1
        st.dropped_packets += missing - edge
        st.edge_missing_packets += edge
        if scan.complete:
            st.complete_scans += 1
        else:
            st.incomplete_scans += 1
            _record(st.incomplete_frame_ids, fid)
            log.debug("Ouster frame %d incomplete: %d valid columns, %d packets missing",
                      fid, scan.n_valid_columns, missing)
        return scan

    def _missing_blocks(self, t_dev: np.ndarray, status: np.ndarray) -> tuple[int, int, int]:
        """(missing, leading, trailing) packet blocks of the column window, in firing order."""
        got = ((t_dev[self._block_cols] != 0) | (status[self._block_cols] != 0)).any(axis=1)
        missing = int(np.count_nonzero(~got))
        if missing == 0 or not got.any():
            return missing, missing, 0
        return missing, int(np.argmax(got)), int(np.argmax(got[::-1]))


# ---------------------------------------------------------------------- pcap
_PCAP_MAGIC = {
    b"\xd4\xc3\xb2\xa1": ("<", 1000),  # little-endian, microseconds
    b"\xa1\xb2\xc3\xd4": (">", 1000),
    b"\x4d\x3c\xb2\xa1": ("<", 1),  # nanoseconds
    b"\xa1\xb2\x3c\x4d": (">", 1),
}
_LINK_ETHERNET, _LINK_RAW, _LINK_SLL, _LINK_IPV4, _LINK_SLL2 = 1, 101, 113, 228, 276
_ETH_IPV4, _ETH_VLAN = 0x0800, (0x8100, 0x88A8, 0x9100)
_FRAG_TIMEOUT_NS = 2_000_000_000
_FRAG_MAX_PENDING = 4096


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
    """IPv4 fragment reassembly keyed by (src, dst, protocol, identification)."""

    def __init__(self) -> None:
        # key -> (capture time of the first fragment, datagram length once known, [(offset, bytes)])
        self.pending: dict[_FragKey, tuple[int, int | None, list[tuple[int, bytes]]]] = {}
        self.abandoned = 0

    def add(self, key: _FragKey, t_ns: int, offset: int, more: bool,
            payload: bytes) -> bytes | None:
        first_ns, total, parts = self.pending.get(key, (t_ns, None, []))
        parts.append((offset, payload))
        if not more:
            total = offset + len(payload)
        self.pending[key] = (first_ns, total, parts)
        if total is not None:
            covered = 0
            for off, data in sorted(parts):
                if off > covered:
                    break
                covered = max(covered, off + len(data))
            if covered >= total:
                del self.pending[key]
                out = bytearray(total)
                for off, data in parts:
                    out[off:off + len(data)] = data[:max(0, total - off)]
                return bytes(out)
        self._expire(t_ns)
        return None

    def _expire(self, t_ns: int) -> None:
        stale = {k for k, v in self.pending.items() if t_ns - v[0] > _FRAG_TIMEOUT_NS}
        excess = len(self.pending) - len(stale) - _FRAG_MAX_PENDING
        if excess > 0:  # oldest first: dicts keep insertion order
            stale.update([k for k in self.pending if k not in stale][:excess])
        for k in stale:
            del self.pending[k]
        self.abandoned += len(stale)


def read_pcap_packets(
    pcap_path: str | Path, lidar_port: int | None = None, imu_port: int | None = None
) -> Iterator[tuple[int, int, bytes]]:
    """Yield `(t_capture_ns, udp_dst_port, payload)` per UDP/IPv4 datagram of a classic pcap, in file order.

    Fragmented datagrams are reassembled and yielded at the capture time of the fragment that completed them.
    With `lidar_port` and/or `imu_port` given, only datagrams to those destination ports are yielded.
    A datagram cut by the capture's snap length is yielded with the bytes captured (the decoder then counts
    it as malformed). A file that ends inside a record stops the iteration with a warning.
    """
    path = Path(pcap_path)
    ports = {p for p in (lidar_port, imu_port) if p is not None}
    if not path.is_file():
        raise PcapError(f"{path}: pcap file not found; pass the path of an Ouster .pcap recording.")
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
        frags = _Reassembler()
        n_records = n_truncated = n_other = 0
        while True:
            hdr = reader.read(16)
            if not hdr:
                break
            if len(hdr) < 16:
                log.warning("%s: file ends inside a record header after %d records", path, n_records)
                break
            sec, frac, incl, orig = rec.unpack(hdr)
            frame = reader.read(incl)
            if len(frame) < incl:
                log.warning("%s: file ends inside record %d (%d of %d bytes)",
                            path, n_records, len(frame), incl)
                break
            n_records += 1
            n_truncated += incl < orig
            t_ns = sec * 1_000_000_000 + frac * frac_ns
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
                continue
            udp_len = int.from_bytes(datagram[4:6], "big")
            yield t_ns, dst_port, datagram[8:max(8, udp_len)] if udp_len >= 8 else datagram[8:]
    lost = frags.abandoned + len(frags.pending)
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
            f"{[p.name for p in found]}; pass the metadata JSON path explicitly."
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

