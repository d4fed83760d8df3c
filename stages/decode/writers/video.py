"""Camera stream: FFMPEGPacket (HEVC) messages -> `<stream>/video.mp4` by stream copy, plus a frame table.

`codecs.hevc.HevcRemuxer` writes the packets into the MP4 without re-encoding and numbers the frames it accepts;
it skips (and counts) malformed packets, packets before the first keyframe with parameter sets, and packets
after a malformed one until the next keyframe. `<stream>/frames/` (VIDEO_FRAMES) has one row per frame of the MP4, in
frame order: the index of its message, `pts`, header stamp, record time, keyframe flag, size, and the camera's
metadata (camera_time, exposure, gain, brightness, line_status) joined from the camera's meta topic by equal
header stamp. The meta table itself is written by a `TableStream`; this writer only keeps a short window of
meta rows for the join (`DecodeParams.video_meta_join_window_ns` of record time), so memory stays bounded: a
frame whose meta has not arrived within that window is written with nulls and counted as unmatched.
"""

from __future__ import annotations

import collections
from fractions import Fraction
from pathlib import Path
from typing import Any

from pipeline.shards import ShardWriter
from schemas.shards import VIDEO_FRAMES
from stages.decode.codecs.hevc import HevcRemuxer, VideoFormatError, parse_ffmpeg_encoding
from stages.decode.params import DecodeParams
from stages.decode.writers.column_buffers import RowBuffer
from stages.decode.writers.protocol import StreamReport, stamp_ns
from stages.decode.writers.topic_stats import TopicLog

VIDEO_FILE = "video.mp4"  # <stream>/video.mp4
FRAMES = "frames"  # <stream>/frames/: VIDEO_FRAMES, row i = frame i of the MP4
_NO_META = (None, None, None, None, None)


class VideoStream:
    """Remuxes one FFMPEGPacket topic; `meta_topic` (ImageMetaData) messages fed to `add` are joined in."""

    def __init__(self, shards: ShardWriter, params: DecodeParams, stream: str, topic: str, msgtype: str,
                 meta_topic: str | None, time_base: Fraction) -> None:
        self.stream = stream
        self.shards = shards
        self.topic = topic
        self.meta_topic = meta_topic
        self.time_base = time_base
        self.join_window_ns = params.video_meta_join_window_ns
        self.log = TopicLog(topic, msgtype, f"{stream}/{FRAMES}", gaps="sequence", params=params)
        self.frames = RowBuffer(shards, f"{stream}/{FRAMES}", VIDEO_FRAMES, params)
        self.path: Path = shards.path / stream / VIDEO_FILE
        self._remuxer: HevcRemuxer | None = None
        self._unsupported: str | None = None
        self._pending: collections.deque[tuple[Any, ...]] = collections.deque()  # frames waiting for meta
        self._meta: dict[int, tuple[Any, ...]] = {}
        self._meta_order: collections.deque[tuple[int, int]] = collections.deque()  # (record time, stamp)
        self._matched = 0
        self._unmatched = 0
        self._packets_in = 0  # packets given to the remuxer: its packet numbering
        self._frames_in = 0
        self._skipped_at: dict[int, tuple[int, bool]] = {}  # remuxer number -> (topic index, before 1st frame)

    def order_key(self, topic: str, msg: Any) -> int | None:
        """Sensor order: pts for video packets, header stamp for meta messages."""
        return int(msg.pts) if topic == self.topic else stamp_ns(msg.header.stamp)

    def add(self, topic: str, index: int, log_time_ns: int, msg: Any) -> None:
        """Take one FFMPEGPacket (video topic) or ImageMetaData (meta topic) message."""
        if topic == self.meta_topic:
            self._add_meta(log_time_ns, msg)
        else:
            self._add_packet(index, log_time_ns, msg)
        self._emit(log_time_ns)

    def skip(self, topic: str, index: int, log_time_ns: int, reason: str, detail: str) -> None:
        """Count a video message that could not be deserialised (meta messages are the meta table's)."""
        if topic == self.topic:
            self.log.seen(log_time_ns)
            self.log.skip(reason, index, detail)

    def _add_meta(self, log_time_ns: int, msg: Any) -> None:
        stamp = stamp_ns(msg.header.stamp)
        self._meta[stamp] = (int(msg.camera_time), int(msg.exposure_time), float(msg.gain), int(msg.brightness),
                             int(msg.line_status))
        self._meta_order.append((log_time_ns, stamp))

    def _add_packet(self, index: int, log_time_ns: int, msg: Any) -> None:
        self.log.seen(log_time_ns, int(msg.pts))
        if self._unsupported is not None:
            self.log.skip("unsupported_encoding", index, self._unsupported)
            return
        if self._remuxer is None:
            try:
                parse_ffmpeg_encoding(str(msg.encoding))
            except VideoFormatError as err:
                self._unsupported = str(err)
                self.log.skip("unsupported_encoding", index, self._unsupported)
                return
            self._remuxer = HevcRemuxer(self.path, int(msg.width), int(msg.height), self.time_base)
        data = bytes(msg.data)
        number = self._packets_in
        self._packets_in += 1
        frame = self._remuxer.add(data, int(msg.pts), bool(int(msg.flags) & 1))
        if frame is None:
            self._skipped_at[number] = (index, self._frames_in == 0)
            return
        self._frames_in += 1
        self._pending.append((frame, index, int(msg.pts), stamp_ns(msg.header.stamp), log_time_ns,
                              bool(int(msg.flags) & 1), len(data)))

    def _emit(self, now_ns: int) -> None:
        """Write the frames whose meta has arrived (or can no longer arrive), in frame order."""
        while self._pending:
            head = self._pending[0]
            meta = self._meta.pop(head[3], None)
            if meta is None:
                if self.meta_topic is not None and now_ns - head[4] <= self.join_window_ns:
                    break
                meta = _NO_META
                self._unmatched += 1
            else:
                self._matched += 1
            self._pending.popleft()
            self.frames.add(head + meta)
        while self._meta_order and now_ns - self._meta_order[0][0] > self.join_window_ns:
            self._meta.pop(self._meta_order.popleft()[1], None)

    def finish(self) -> StreamReport:
        """Close the MP4, write the remaining frames, and report the remux counts."""
        self._emit(1 << 62)
        self.frames.flush()
        video: dict[str, Any] | None = None
        if self._remuxer is not None:
            stats = self._remuxer.close()
            bad = set(stats.bad_packet_indices)
            for number, (index, before_first) in sorted(self._skipped_at.items()):
                reason = "malformed" if number in bad else (
                    "before_first_keyframe" if before_first else "after_malformed_packet")
                self.log.skip(reason, index)
            video = {"file": VIDEO_FILE if self.path.is_file() else None, "codec": "hevc", "remux": "stream copy",
                     "time_base": str(self.time_base), "frames": stats.n_frames,
                     "keyframe_flag_mismatch": stats.n_keyframe_flag_mismatch}
            if self.path.is_file():
                self.shards.add_file(self.stream, VIDEO_FILE)
        counts = {"video_packets": self.log.messages, "frames": self.frames.rows,
                  "skipped_packets": self.log.n_skipped}
        info = {"topics": {self.topic: self.log.info()}, "video": video,
                "meta_join": {"topic": self.meta_topic, "matched": self._matched, "unmatched": self._unmatched}}
        return StreamReport(counts, info)
