"""CAN stream: can_msgs/Frame messages -> raw frame table and, with a DBC, a wide decoded-signal table.

`<stream>/frames/` (CAN_FRAMES): every frame as received (record time, header stamp, id, flags, dlc, the 8 data
bytes). `<stream>/signals/` (`can_signals_schema`): one row per frame of a message the DBC defines, one float64
column `<MESSAGE>.<SIGNAL>` per signal of every DBC message (NaN in rows of other messages and where decoding
failed), so the schema is the same in every part. Frames are decoded in blocks of `can_block_frames`
(`DecodeParams`) with `codecs.can.CanSignalDecoder` (each distinct payload once). Unknown ids and failed decodes
are counted per id and reason (failed ones by frame number = row of `frames/`). Remote (RTR) and error frames
are kept in `frames/` only.
Gaps are not computed: the topic multiplexes many ids at different rates (per-id counts are reported instead).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
from cantools.database.can import Database

from pipeline.shards import ShardWriter
from schemas.shards import CAN_FRAMES, can_signals_schema
from stages.decode.codecs.can import CAN_EFF_FLAG, CanSignalDecoder, DbcWarning
from stages.decode.params import DecodeParams
from stages.decode.writers.column_buffers import bound_part_rows
from stages.decode.writers.protocol import StreamReport, stamp_ns
from stages.decode.writers.topic_stats import TopicLog


class CanStream:
    """Writes one can_msgs/Frame topic; `db` (with its load warnings) enables the signal table."""

    def __init__(self, shards: ShardWriter, params: DecodeParams, stream: str, topic: str, msgtype: str,
                 db: Database | None, dbc_name: str | None, dbc_warnings: list[DbcWarning]) -> None:
        self.stream = stream
        self.log = TopicLog(topic, msgtype, f"{stream}/frames", gaps=None, params=params)
        self.frames = shards.table(f"{stream}/frames", CAN_FRAMES)
        bound_part_rows(self.frames, params)
        self.block_frames = params.can_block_frames
        self.dbc_name = dbc_name
        self.dbc_warnings = dbc_warnings
        self.decoder: CanSignalDecoder | None = None
        self._columns: list[str] = []
        if db is not None:
            self.decoder = CanSignalDecoder(db, [m.name for m in db.messages], max_indices=params.max_decoder_indices)
            self._columns = [c for m in db.messages for c in CanSignalDecoder.columns_of(m)]
            self._columns = list(dict.fromkeys(self._columns))
            self.signals = shards.table(f"{stream}/signals", can_signals_schema(self._columns))
            bound_part_rows(self.signals, params)  # a DBC such as Mazda's has 500+ signal columns
            self._known = {m.frame_id | (CAN_EFF_FLAG if m.is_extended_frame else 0) for m in db.messages}
        self._rows: list[tuple[int, int, int, bool, bool, bool, int, bytes]] = []
        self._n_frames = 0
        self._n_signal_rows = 0

    def order_key(self, topic: str, msg: Any) -> int | None:
        """Receive order: the header stamp (socketcan's receive time)."""
        return stamp_ns(msg.header.stamp)

    def add(self, topic: str, index: int, log_time_ns: int, msg: Any) -> None:
        """Queue one frame; a block is written every `block_frames` frames."""
        self.log.seen(log_time_ns)
        data = bytes(np.asarray(msg.data, dtype=np.uint8).tobytes()[:8]).ljust(8, b"\0")
        self._rows.append((log_time_ns, stamp_ns(msg.header.stamp), int(msg.id), bool(msg.is_extended),
                           bool(msg.is_rtr), bool(msg.is_error), int(msg.dlc), data))
        if len(self._rows) >= self.block_frames:
            self._flush()

    def skip(self, topic: str, index: int, log_time_ns: int, reason: str, detail: str) -> None:
        """Count a message that could not be deserialised."""
        self.log.seen(log_time_ns)
        self.log.skip(reason, index, detail)

    def _flush(self) -> None:
        if not self._rows:
            return
        log_ns, stamp, ids, ext, rtr, err, dlc, data = zip(*self._rows, strict=True)
        self._rows = []
        first = self._n_frames
        self._n_frames += len(ids)
        cols: dict[str, np.ndarray] = {
            "log_time_ns": np.array(log_ns, np.int64), "header_stamp_ns": np.array(stamp, np.int64),
            "id": np.array(ids, np.uint32), "is_extended": np.array(ext, bool), "is_rtr": np.array(rtr, bool),
            "is_error": np.array(err, bool), "dlc": np.array(dlc, np.uint8),
        }
        joined = b"".join(data)
        raw = pa.FixedSizeBinaryArray.from_buffers(pa.binary(8), len(data), [None, pa.py_buffer(joined)])
        self.frames.append({**cols, "data": raw})
        if self.decoder is None:
            return
        payload = np.frombuffer(joined, dtype=np.uint8).reshape(-1, 8)
        values = self.decoder.decode(cols["id"], payload, cols["dlc"], is_extended=cols["is_extended"],
                                     first_index=first)
        keys = cols["id"].astype(np.int64) | np.where(cols["is_extended"], CAN_EFF_FLAG, 0)
        keep = np.isin(keys, list(self._known)) & ~(cols["is_rtr"] | cols["is_error"])
        out = {name: cols[name][keep] for name in ("log_time_ns", "header_stamp_ns", "id")}
        out.update({c: values[c][keep] for c in self._columns})
        self.signals.append(out)
        self._n_signal_rows += int(keep.sum())

    def finish(self) -> StreamReport:
        """Write the last block and report frame, decode and DBC counts."""
        self._flush()
        counts = {"frames": self._n_frames, "signal_rows": self._n_signal_rows, "skipped_messages": self.log.n_skipped}
        info: dict[str, Any] = {"topics": {self.log.topic: self.log.info()}, "dbc": None}
        if self.decoder is not None:
            st = self.decoder.stats
            info["dbc"] = {"file": self.dbc_name, "warnings": [w.message for w in self.dbc_warnings],
                           "signals": len(self._columns)}
            info["decode"] = {"decoded_frames": st.decoded_frames, "unknown_frames": st.unknown_frames,
                              "unknown_ids": {str(k): v for k, v in sorted(st.unknown_ids.items())},
                              "failed_frames": st.failed_frames, "failed_indices": st.failed_indices,
                              "failed_reasons": st.failed_reasons,
                              "frames_per_id": {str(k): v for k, v in sorted(st.frames_per_id.items())}}
        return StreamReport(counts, info)
