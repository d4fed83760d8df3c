"""Ouster stream: PacketMsg messages (or pcap datagrams) -> one NPZ per scan, a scan index, IMU packets.

Output under `<stream>/`:

- `metadata.json`: the sensor metadata JSON the packets were decoded with (copied verbatim);
- `scans/scan_<NNNNNN>.npz`, one per scan in decode order: every pixel field of the packet profile, (H, W) in
  ouster-sdk's dtype (`codecs.ouster.field_name`: `range_mm` uint32 (0 = no return), `signal` uint16,
  `reflectivity` uint8, `nir` uint16, `flags` uint8; a dual-return profile adds `range2_mm`, `signal2`,
  `reflectivity2`, `flags2`; a field the profile lacks is absent) -- STAGGERED, as the sensor reports
  (`ouster.sdk.core.destagger` to view) -- and per column (W,): `t_dev_ns` int64 sensor clock (0 for missing
  columns), `status` uint32, `measurement_id` uint16; scalars `frame_id`, `complete`. The manifest's stream info
  lists the members (`fields`), the profile (`udp_profile_lidar`) and `returns` (1 or 2);
- `index/` (LIDAR_SCAN_INDEX): one row per scan, with the record times of its first and last packet;
- `imu/` (OUSTER_IMU): one row per IMU packet (LEGACY IMU profile).

`codecs.ouster.OusterScanDecoder` classifies packets by size; a payload that is neither lidar nor IMU packet size
is counted as malformed (with its topic and index) and skipped. The decoder's own counters (dropped, incomplete, init_id
and serial mismatches, late packets, frame-id restarts) go into the manifest; the packet numbers there (and in
`imu/`) count the stream's packets in decode order, over all its topics. Packets are decoded in firing order
(frame id, measurement id), restored by the dispatcher from the bag's record order.
"""

from __future__ import annotations

import collections
import dataclasses
from typing import Any

import numpy as np

from pipeline.shards import ShardWriter
from schemas.shards import LIDAR_SCAN_INDEX, OUSTER_IMU
from stages.decode.codecs.ouster import OusterScan, OusterScanDecoder
from stages.decode.params import DecodeParams
from stages.decode.writers.column_buffers import RowBuffer
from stages.decode.writers.protocol import StreamReport
from stages.decode.writers.topic_stats import TopicLog

METADATA_FILE = "metadata.json"  # <stream>/metadata.json: the sensor metadata the packets were decoded with
SCANS = "scans"  # <stream>/scans/scan_<NNNNNN>.npz
INDEX = "index"  # <stream>/index/: LIDAR_SCAN_INDEX
IMU = "imu"  # <stream>/imu/: OUSTER_IMU
_FRAME_ID_MOD = 1 << 16  # Ouster frame ids are 16-bit


def scan_name(seq: int) -> str:
    """NPZ shard name (without `.npz`) of scan `seq` (0-based, decode order) in `<stream>/scans`."""
    return f"scan_{seq:06d}"


class LidarStream:
    """Decodes the packets of one Ouster sensor (one or more topics, or a pcap) into `<stream>/...`.

    `params.lidar_compress_npz`: deflate the NPZ members (smaller, but ~35 ms per 64x1024 scan on one core, 4x
    the decode itself); off by default: uncompressed scans are no larger than the packets in the bag.
    """

    def __init__(self, shards: ShardWriter, params: DecodeParams, stream: str, metadata_json: str,
                 metadata_source: str) -> None:
        self.stream = stream
        self.shards = shards
        self.params = params
        self.metadata_source = metadata_source
        self.compress = params.lidar_compress_npz
        self.decoder = OusterScanDecoder(metadata_json, soft_id_check=params.ouster_soft_id_check,
                                         max_indices=params.max_decoder_indices,
                                         recent_frames=params.ouster_recent_frames)
        self._metadata_json = metadata_json
        self.index = RowBuffer(shards, f"{stream}/{INDEX}", LIDAR_SCAN_INDEX, params)
        self.logs: dict[str, TopicLog] = {}
        self._log_times: collections.OrderedDict[int, int] = collections.OrderedDict()
        self._imu_log: dict[int, int] = {}  # stream packet number -> record time, for IMU packets
        self._n_packets = 0
        self._n_scans = 0
        self._t_range = [-1, -1]
        self._sizes = (int(self.decoder.pf.lidar_packet_size), int(self.decoder.pf.imu_packet_size))
        self._header_size = int(self.decoder.pf.packet_header_size)  # a column header starts: ts u64, meas. id u16
        self._key_fid: int | None = None

    def topic_log(self, topic: str, msgtype: str) -> TopicLog:
        """The bookkeeping of one input topic (created on first use)."""
        if topic not in self.logs:
            self.logs[topic] = TopicLog(topic, msgtype, f"{self.stream}/{SCANS}", gaps=None, params=self.params)
        return self.logs[topic]

    def order_key(self, topic: str, msg: Any) -> int | None:
        """Firing order of a lidar packet: (unwrapped frame id, measurement id of its first column); None for
        other packets (IMU, malformed), which keep their record-order position."""
        buf = np.asarray(msg.buf, dtype=np.uint8)
        if buf.shape[0] != self._sizes[0]:
            return None
        fid = int(self.decoder.pf.frame_id(buf))
        if self._key_fid is None:
            self._key_fid = fid
        else:
            self._key_fid += (fid - self._key_fid + _FRAME_ID_MOD // 2) % _FRAME_ID_MOD - _FRAME_ID_MOD // 2
        h = self._header_size
        return self._key_fid * _FRAME_ID_MOD + (int(buf[h + 8]) | int(buf[h + 9]) << 8)

    def add(self, topic: str, index: int, log_time_ns: int, msg: Any) -> None:
        """Decode one PacketMsg message (its `buf`)."""
        self.add_packet(topic, index, log_time_ns, np.asarray(msg.buf, dtype=np.uint8))

    def add_packet(self, topic: str, index: int, log_time_ns: int, payload: np.ndarray | bytes) -> None:
        """Decode one UDP payload received on `topic` (its `index` there) at `log_time_ns`."""
        log = self.logs[topic]
        log.seen(log_time_ns)
        data = np.frombuffer(payload, dtype=np.uint8) if isinstance(payload, bytes) else payload
        if data.shape[0] not in self._sizes:
            log.skip("malformed", index, f"{data.shape[0]} B, lidar packets are {self._sizes[0]} B, "
                                         f"IMU packets {self._sizes[1]} B")
        number = self._n_packets
        self._n_packets += 1
        if data.shape[0] == self._sizes[1]:
            self._imu_log[number] = log_time_ns
        else:
            self._log_times[number] = log_time_ns
            while len(self._log_times) > self.params.lidar_packet_log_times:
                self._log_times.popitem(last=False)
        for scan in self.decoder.add_packet(data, number):
            self._write(scan)

    def skip(self, topic: str, index: int, log_time_ns: int, reason: str, detail: str) -> None:
        """Count a message that could not be deserialised."""
        log = self.logs[topic]
        log.seen(log_time_ns)
        log.skip(reason, index, detail)

    def _write(self, scan: OusterScan) -> None:
        seq = self._n_scans
        self._n_scans += 1
        self.shards.write_npz(
            f"{self.stream}/{SCANS}", scan_name(seq), compressed=self.compress,
            **scan.fields,
            t_dev_ns=scan.t_dev_ns, status=scan.status, measurement_id=scan.measurement_id,
            frame_id=np.array(scan.frame_id, dtype=np.int64), complete=np.array(scan.complete),
        )
        valid = np.flatnonzero(scan.status & 1)
        first_t = int(scan.t_dev_ns[valid[0]]) if valid.size else -1
        last_t = int(scan.t_dev_ns[valid[-1]]) if valid.size else -1
        if valid.size:
            self._t_range[0] = first_t if self._t_range[0] < 0 else min(self._t_range[0], first_t)
            self._t_range[1] = max(self._t_range[1], last_t)
        logs = [self._log_times.pop(int(i), -1) for i in scan.packet_indices]
        known = [t for t in logs if t >= 0]
        self.index.add((seq, scan.frame_id, first_t, last_t, scan.complete, scan.n_valid_columns,
                        scan.n_missing_packets, int(scan.packet_indices.size),
                        min(known) if known else -1, max(known) if known else -1))

    def finish(self) -> StreamReport:
        """Emit the scans still held by the decoder, write the IMU table and metadata, and report."""
        for scan in self.decoder.finish():
            self._write(scan)
        self.index.flush()
        self.shards.add_file(self.stream, METADATA_FILE).write_text(self._metadata_json)
        imu = self.decoder.imu_table()
        if imu["index"].size:
            self._write_imu(imu)
        stats = dataclasses.asdict(self.decoder.stats)
        stats["malformed_sizes"] = {str(k): v for k, v in stats["malformed_sizes"].items()}
        stats["init_id_mismatch_values"] = {str(k): v for k, v in stats["init_id_mismatch_values"].items()}
        st = self.decoder.stats
        counts = {"packets": st.packets, "lidar_packets": st.lidar_packets, "imu_packets": st.imu_packets,
                  "scans": st.scans, "complete_scans": st.complete_scans, "incomplete_scans": st.incomplete_scans,
                  "dropped_packets": st.dropped_packets, "malformed_packets": st.malformed_packets,
                  "init_id_mismatch_packets": st.init_id_mismatch_packets}
        fmt = self.decoder.info.format
        info = {
            "topics": {t: log.info() for t, log in self.logs.items()},
            "metadata_source": self.metadata_source,
            "serial": int(self.decoder.info.sn),
            "init_id": int(self.decoder.info.init_id),
            "pixels_per_column": int(fmt.pixels_per_column),
            "columns_per_frame": int(fmt.columns_per_frame),
            "udp_profile_lidar": self.decoder.profile,
            "fields": [self.decoder.field_names[f] for f in self.decoder.chan_fields],
            "returns": self.decoder.returns,
            "t_dev_ns_range": self._t_range,
            "decoder": stats,
        }
        return StreamReport(counts, info)

    def _write_imu(self, imu: dict[str, np.ndarray]) -> None:
        number = imu["index"]
        log_ns = np.array([self._imu_log.get(int(k), -1) for k in number], dtype=np.int64)
        cols = {"packet": number, "log_time_ns": log_ns,
                "t_dev_ns": imu["t_dev_ns"], "sys_t_dev_ns": imu["sys_t_dev_ns"],
                "accel_t_dev_ns": imu["accel_t_dev_ns"], "gyro_t_dev_ns": imu["gyro_t_dev_ns"]}
        for a, axis in enumerate("xyz"):
            cols[f"accel_{axis}_mps2"] = imu["accel_mps2"][:, a]
            cols[f"gyro_{axis}_radps"] = imu["gyro_radps"][:, a]
        self.shards.table(f"{self.stream}/{IMU}", OUSTER_IMU).append(cols)
