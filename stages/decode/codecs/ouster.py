"""Ouster LiDAR packets -> staggered scans, with every packet accounted for.

Packets come either from a bag (`ouster_sensor_msgs/msg/PacketMsg.buf`, lidar and IMU packets on their own
topics or mixed) or from an Ouster `.pcap` (`ouster_pcap`). `OusterScanDecoder` wraps ouster-sdk 1.0.1 core
(`SensorInfo`, `PacketFormat`, `FrameBatcher`, `LidarFrame`) and classifies each packet by size:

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
"""

from __future__ import annotations

import collections
import logging
from dataclasses import dataclass, field

import numpy as np
from ouster.sdk import core
from ouster.sdk.core import ChanField

from pipeline.errors import OctoError
from stages.decode.params import DecodeParams

log = logging.getLogger(__name__)

STANDARD_GRAVITY_MPS2 = 9.80665  # ouster-sdk's ImuPacket.accel() uses the same factor
_DEFAULTS = DecodeParams()


class OusterMetadataError(OctoError):
    """The Ouster metadata JSON cannot be parsed, or describes a packet profile we do not decode."""


# ouster-sdk channel field -> scan-file member (second return: `*2`). Other fields: the SDK name in lower case.
FIELD_NAMES: dict[str, str] = {
    ChanField.RANGE: "range_mm", ChanField.RANGE2: "range2_mm",
    ChanField.SIGNAL: "signal", ChanField.SIGNAL2: "signal2",
    ChanField.REFLECTIVITY: "reflectivity", ChanField.REFLECTIVITY2: "reflectivity2",
    ChanField.NEAR_IR: "nir", ChanField.FLAGS: "flags", ChanField.FLAGS2: "flags2",
}
UNDECODABLE_PROFILES = ("UNKNOWN", "OFF")


def field_name(chan_field: str) -> str:
    """The scan-file member name of an ouster-sdk channel field (`RANGE` -> `range_mm`, `ZONE_MASK` -> `zone_mask`)."""
    return FIELD_NAMES.get(chan_field, str(chan_field).lower())


@dataclass(frozen=True, eq=False)
class OusterScan:
    """One LiDAR frame in STAGGERED column order (column = one firing time; see `core.destagger`).

    `fields`: every pixel field the packet profile carries, (H, W) in ouster-sdk's dtype, named by `field_name`
    (`range_mm` uint32 (0 = no return), `signal` uint16, `reflectivity` uint8, `nir` uint16, `flags` uint8; the
    second return of a dual profile as `range2_mm`, `signal2`, `reflectivity2`, `flags2`; e.g. `zone_mask`,
    `raw32_word1`.. for other profiles). A field the profile lacks is absent. `range_mm`, `signal`,
    `reflectivity`, `nir` are shortcuts (None when absent). Column arrays are (W,): `t_dev_ns` int64
    sensor-clock time, `status` uint32 (bit 0 = valid; 0 for missing columns), `measurement_id` uint16.
    `complete` is ouster-sdk's `LidarFrame.complete()` (every column of the column window valid);
    `n_missing_packets` counts packet-sized blocks of the window that never arrived; `packet_indices` (P,)
    int64 are the `index` values of the packets that went into this scan, in arrival order.
    """

    frame_id: int
    fields: dict[str, np.ndarray]
    t_dev_ns: np.ndarray
    status: np.ndarray
    measurement_id: np.ndarray
    complete: bool
    n_valid_columns: int
    n_missing_packets: int
    packet_indices: np.ndarray

    @property
    def range_mm(self) -> np.ndarray | None:
        """First-return range (mm), None for a profile without RANGE."""
        return self.fields.get("range_mm")

    @property
    def signal(self) -> np.ndarray | None:
        """First-return signal, None for a profile without SIGNAL."""
        return self.fields.get("signal")

    @property
    def reflectivity(self) -> np.ndarray | None:
        """First-return reflectivity, None for a profile without REFLECTIVITY."""
        return self.fields.get("reflectivity")

    @property
    def nir(self) -> np.ndarray | None:
        """Near-infrared, None for a profile without NEAR_IR."""
        return self.fields.get("nir")


@dataclass
class OusterDecodeStats:
    """Counts over every packet given to one decoder. Index lists keep the decoder's first `max_indices`."""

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


def _record(values: list[int], value: int, limit: int) -> None:
    if len(values) < limit:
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
        max_indices: packet indices / frame ids kept per list of `stats` (the counters keep counting).
        recent_frames: emitted frame ids remembered to tell a late packet from a frame-id restart.
    Defaults: `DecodeParams`.
    """

    def __init__(self, metadata_json: str, soft_id_check: bool = _DEFAULTS.ouster_soft_id_check,
                 max_indices: int = _DEFAULTS.max_decoder_indices,
                 recent_frames: int = _DEFAULTS.ouster_recent_frames) -> None:
        try:
            self.info = core.SensorInfo(metadata_json)
        except Exception as e:  # ouster-sdk raises RuntimeError/ValueError subtypes with its own text
            raise OusterMetadataError(
                f"Ouster metadata JSON could not be parsed by ouster-sdk: {e}. Pass the sensor's own "
                "metadata JSON (bag topic /ouster/metadata, or the .json written beside the pcap)."
            ) from e
        self.pf = core.PacketFormat(self.info)
        self.soft_id_check = soft_id_check
        self.max_indices = max_indices
        self.recent_frames = recent_frames
        self.stats = OusterDecodeStats()
        profile = str(self.info.format.udp_profile_lidar).rsplit(".", 1)[-1]
        if profile in UNDECODABLE_PROFILES:
            raise OusterMetadataError(
                f"Ouster metadata has udp_profile_lidar {profile}: no lidar packet format to decode with. Pass the "
                "metadata JSON the sensor wrote for this recording (its lidar_data_format.udp_profile_lidar)."
            )
        self.profile = profile
        self.chan_fields = tuple(sorted(core.LidarFrame(self.info).fields))
        self.field_names = {f: field_name(f) for f in self.chan_fields}
        self.returns = 2 if "range2_mm" in self.field_names.values() else 1
        self._lidar_size = self.pf.lidar_packet_size
        self._imu_size = self.pf.imu_packet_size
        # LEGACY packets carry neither init_id nor serial (ouster-sdk's `validate` checks neither for them).
        legacy = profile == "LEGACY"
        self._expect_init_id = 0 if legacy else int(self.info.init_id)
        self._expect_sn = 0 if legacy else int(self.info.sn)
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
            _record(st.malformed_indices, index, self.max_indices)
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
        self._emitted = collections.deque(maxlen=self.recent_frames)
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
            fields={name: np.array(frame.field(f)) for f, name in self.field_names.items()},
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
            _record(st.incomplete_frame_ids, fid, self.max_indices)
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
