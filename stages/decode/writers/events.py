"""Event camera stream: EventPacket (EVT3) messages -> clean CD events, triggers, quarantine, packet table.

Output under `<stream>/` (schemas in `schemas.shards`):

- `cd/` (EVENTS_CD) and `trigger/` (EVENTS_TRIGGER): the clean stream, sensor time int64 µs, non-decreasing;
- `quarantine/cd/`, `quarantine/trigger/`: what `codecs.evt3.Evt3Decoder` held apart (untrusted time, out of
  bounds), each row with its reason, its span and the packet it was decoded from; `quarantine/spans/`: one row
  per corrupt span, merged across the packets it covers;
- `packets/` (EVENT_PACKETS): one row per message (header stamp, record time, seq, sizes, what its feed
  released), so later stages can relate sensor time to host time.

One `Evt3Decoder` decodes the whole topic, fed in sensor (`seq`) order. A packet's feed releases the events
decoded up to its last confirmed TIME_HIGH; events after that (at most one 4096 µs tick) come with the next
packet's feed (the decoder's lag-one confirmation), so `n_cd`, `first_t_us`, `last_t_us` of a packet row
describe what was released with it; the last packet's tail is released at the end (manifest count
`cd_events_released_at_end`). A packet that is not a whole number of 16-bit words, or whose encoding is not
evt3 (counted per encoding as `unsupported encoding <name>`, e.g. evt2, libcaer_cmp), is skipped and counted
with its index (status column) and never reaches the decoder. Messages are
indexed by their position on the topic in the bag's record order (`packet` columns).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.errors import OctoError
from pipeline.shards import ShardWriter
from schemas.shards import (
    EVENT_PACKETS,
    EVENTS_CD,
    EVENTS_QUARANTINE_CD,
    EVENTS_QUARANTINE_SPANS,
    EVENTS_QUARANTINE_TRIGGER,
    EVENTS_TRIGGER,
    PACKET_MALFORMED,
    PACKET_OK,
    PACKET_UNSUPPORTED,
)
from stages.decode.codecs.evt3 import (
    REASON_BEFORE_FIRST_TIME_HIGH,
    REASON_OUT_OF_BOUNDS,
    REASON_TIME_BACKWARD,
    REASON_TIME_HIGH_CORRUPT,
    CorruptSpan,
    Evt3Chunk,
    Evt3Decoder,
    Evt3FormatError,
)
from stages.decode.params import DecodeParams
from stages.decode.writers.column_buffers import ColumnBuffer, RowBuffer
from stages.decode.writers.protocol import StreamReport, stamp_ns
from stages.decode.writers.topic_stats import TopicLog

REASON_NAMES = {
    REASON_BEFORE_FIRST_TIME_HIGH: "before_first_time_high",
    REASON_TIME_HIGH_CORRUPT: "time_high_jump",
    REASON_TIME_BACKWARD: "time_backward",
    REASON_OUT_OF_BOUNDS: "out_of_bounds",
}


class EventStreamError(OctoError):
    """An event stream that cannot be decoded at all (no sensor size known)."""


class _Span:
    """One corrupt span, accumulated over the chunks that report it."""

    def __init__(self, row: int, span: CorruptSpan, packet: int) -> None:
        self.row = row
        self.reason = span.reason
        self.stream_word_start = span.stream_word_start
        self.t_lo_us = span.t_lo_us
        self.first_packet = packet
        self.stream_word_stop = -1
        self.t_hi_us = -1
        self.n_events = 0
        self.n_triggers = 0
        self.last_packet = packet

    def update(self, span: CorruptSpan, packet: int) -> None:
        self.n_events += span.n_events
        self.n_triggers += span.n_triggers
        self.last_packet = packet
        if not span.open:
            self.stream_word_stop, self.t_hi_us = span.stream_word_stop, span.t_hi_us

    def row_tuple(self) -> tuple[Any, ...]:
        return (self.row, self.reason, self.stream_word_start, self.stream_word_stop, self.t_lo_us, self.t_hi_us,
                self.n_events, self.n_triggers, self.first_packet, self.last_packet)

    def info(self) -> dict[str, Any]:
        return {"reason": self.reason, "t_lo_us": self.t_lo_us, "t_hi_us": self.t_hi_us, "n_events": self.n_events,
                "n_triggers": self.n_triggers, "packets": [self.first_packet, self.last_packet]}


class EventCameraStream:
    """Decodes one EventPacket topic into `<stream>/...` (see the module docstring).

    width/height (px): the sensor size from the rig's camera model; None takes it from the first message.
    """

    def __init__(self, shards: ShardWriter, params: DecodeParams, stream: str, topic: str, msgtype: str,
                 width: int | None = None, height: int | None = None) -> None:
        self.stream = stream
        self.params = params
        self.width, self.height = width, height
        self.log = TopicLog(topic, msgtype, f"{stream}/cd", gaps="sequence", params=params)
        self.cd = ColumnBuffer(shards, f"{stream}/cd", EVENTS_CD, params)
        self.trigger = ColumnBuffer(shards, f"{stream}/trigger", EVENTS_TRIGGER, params,
                                    flush_rows=params.trigger_flush_rows)
        self.q_cd = ColumnBuffer(shards, f"{stream}/quarantine/cd", EVENTS_QUARANTINE_CD, params)
        self.q_trigger = ColumnBuffer(shards, f"{stream}/quarantine/trigger", EVENTS_QUARANTINE_TRIGGER, params,
                                      flush_rows=params.trigger_flush_rows)
        self.packets = RowBuffer(shards, f"{stream}/packets", EVENT_PACKETS, params)
        self.spans_table = RowBuffer(shards, f"{stream}/quarantine/spans", EVENTS_QUARANTINE_SPANS, params)
        self._decoder: Evt3Decoder | None = None
        self._spans: dict[int, _Span] = {}  # by stream_word_start
        self._reason_counts: dict[str, int] = {}
        self._words = {"rollovers": 0, "others": 0, "continued": 0, "unknown": 0}
        self._t_range = [-1, -1]
        self._size_mismatch: list[int] = []

    # ---------------------------------------------------------------------------------------------- feeding
    def order_key(self, topic: str, msg: Any) -> int | None:
        """Sensor order of packets: their sequence number."""
        return int(msg.seq)

    def add(self, topic: str, index: int, log_time_ns: int, msg: Any) -> None:
        """Decode one EventPacket message."""
        self.log.seen(log_time_ns, int(msg.seq))
        row = [index, log_time_ns, stamp_ns(msg.header.stamp), int(msg.seq), int(len(msg.events))]
        encoding = str(msg.encoding).lower()
        if encoding != "evt3":
            # counted per encoding ("unsupported encoding evt2"), so the manifest names what the topic carries
            name = "".join(c if c.isprintable() else "?" for c in str(msg.encoding))[:40] or "''"
            self.log.skip(f"unsupported encoding {name}", index, f"encoding {msg.encoding!r} (only evt3 is decoded)")
            self.packets.add((*row, PACKET_UNSUPPORTED, 0, 0, 0, -1, -1))
            return
        decoder = self._decoder or self._start(int(msg.width), int(msg.height), index)
        try:
            chunk = decoder.feed(np.asarray(msg.events, dtype=np.uint8))
        except Evt3FormatError as err:
            self.log.skip("malformed", index, str(err))
            self.packets.add((*row, PACKET_MALFORMED, 0, 0, 0, -1, -1))
            return
        first, last = _time_span(chunk)
        n_q = self._take(chunk, index, first, last)
        self.packets.add((*row, PACKET_OK, int(chunk.t_us.size), int(chunk.trig_t_us.size), n_q, first, last))

    def skip(self, topic: str, index: int, log_time_ns: int, reason: str, detail: str) -> None:
        """Count a message that could not be deserialised."""
        self.log.seen(log_time_ns)
        self.log.skip(reason, index, detail)
        self.packets.add((index, log_time_ns, -1, -1, -1, PACKET_MALFORMED, 0, 0, 0, -1, -1))

    def _start(self, msg_width: int, msg_height: int, index: int) -> Evt3Decoder:
        """The decoder, sized by the message (the sensor's own word) unless it leaves the size at 0."""
        if msg_width > 0 and msg_height > 0:
            if self.width is not None and self.height is not None and (msg_width, msg_height) != (
                    self.width, self.height):
                self._size_mismatch = [index, self.width, self.height]
            self.width, self.height = msg_width, msg_height
        if self.width is None or self.height is None:
            raise EventStreamError(
                f"{self.log.topic}: EventPacket {index} has size {msg_width}x{msg_height} px and the rig gives "
                "none; pass --rig with the camera's resolution"
            )
        try:
            p = self.params
            self._decoder = Evt3Decoder(self.width, self.height, p.evt3_max_time_high_jumps, p.evt3_relock_words,
                                        p.evt3_relock_behind_ticks)
        except ValueError as err:  # a size EVT3 cannot address
            raise EventStreamError(f"{self.log.topic}: EventPacket {index}: {err}") from None
        return self._decoder

    def _take(self, chunk: Evt3Chunk, packet: int, first: int, last: int) -> int:
        """Queue a chunk's clean and quarantined rows (`first`, `last`: its clean time span, `_time_span`);
        returns the number quarantined."""
        if chunk.t_us.size:
            self.cd.add(t_us=chunk.t_us, x=chunk.x, y=chunk.y, p=chunk.p)
        if chunk.trig_t_us.size:
            self.trigger.add(t_us=chunk.trig_t_us, edge=chunk.trig_edge, id=chunk.trig_id)
        words = self._words
        words["rollovers"] += chunk.n_rollovers
        words["others"] += chunk.n_others
        words["continued"] += chunk.n_continued
        words["unknown"] += chunk.n_unknown
        if first >= 0:
            self._t_range[0] = first if self._t_range[0] < 0 else self._t_range[0]
            self._t_range[1] = max(self._t_range[1], last)
        q = chunk.quarantine
        n_q = int(q.t_us.size + q.trig_t_us.size)
        if n_q == 0 and not q.spans:
            return 0
        rows = np.array([self._span(s, packet).row for s in q.spans] + [-1], dtype=np.int64)
        self.q_cd.add(t_us=q.t_us, x=q.x, y=q.y, p=q.p, reason=q.reason, span=rows[q.span],
                      packet=np.full(q.t_us.size, packet, dtype=np.int64))
        self.q_trigger.add(t_us=q.trig_t_us, edge=q.trig_edge, id=q.trig_id, reason=q.trig_reason,
                           span=rows[q.trig_span], packet=np.full(q.trig_t_us.size, packet, dtype=np.int64))
        for codes in (q.reason, q.trig_reason):
            values, counts = np.unique(codes, return_counts=True)
            for code, n in zip(values.tolist(), counts.tolist(), strict=True):
                name = REASON_NAMES.get(code, f"reason_{code}")
                self._reason_counts[name] = self._reason_counts.get(name, 0) + n
        return n_q

    def _span(self, span: CorruptSpan, packet: int) -> _Span:
        """The stream-level span record of a chunk's span (created on first sight), updated."""
        rec = self._spans.get(span.stream_word_start)
        if rec is None:
            rec = self._spans[span.stream_word_start] = _Span(len(self._spans), span, packet)
        rec.update(span, packet)
        return rec

    # ---------------------------------------------------------------------------------------------- finishing
    def finish(self) -> StreamReport:
        """Release the decoder's held-back events, flush every table, and report."""
        tail = (0, 0)
        if self._decoder is not None:
            chunk = self._decoder.flush()
            self._take(chunk, -1, *_time_span(chunk))
            tail = (int(chunk.t_us.size), int(chunk.trig_t_us.size))
        for rec in self._spans.values():
            self.spans_table.add(rec.row_tuple())
        for buf in (self.cd, self.trigger, self.q_cd, self.q_trigger, self.packets, self.spans_table):
            buf.flush()
        n_q_cd, n_q_trig = self.q_cd.rows, self.q_trigger.rows
        counts = {"packets": self.log.messages, "cd_events": self.cd.rows, "triggers": self.trigger.rows,
                  "quarantined_cd_events": n_q_cd, "quarantined_triggers": n_q_trig,
                  "corrupt_spans": len(self._spans), "skipped_packets": self.log.n_skipped,
                  "cd_events_released_at_end": tail[0], "triggers_released_at_end": tail[1]}
        spans = list(self._spans.values())
        info: dict[str, Any] = {
            "topics": {self.log.topic: self.log.info()},
            "sensor_size_px": [self.width, self.height],
            "t_us_range": self._t_range,
            "evt3_words": dict(self._words),
            "quarantine": {
                "cd_events": n_q_cd, "triggers": n_q_trig, "by_reason": dict(sorted(self._reason_counts.items())),
                "spans": [s.info() for s in spans[:self.params.max_listed_per_topic]],
                "t_us_range": _spans_range(spans),
            },
        }
        if self._size_mismatch:
            info["size_mismatch"] = {"packet": self._size_mismatch[0], "rig_size_px": self._size_mismatch[1:]}
        return StreamReport(counts, info)


def _time_span(chunk: Evt3Chunk) -> tuple[int, int]:
    """First and last clean time (CD or trigger) of a chunk, µs; (-1, -1) when it has none."""
    t, trig = chunk.t_us, chunk.trig_t_us
    if not trig.size:
        return (int(t[0]), int(t[-1])) if t.size else (-1, -1)
    if not t.size:
        return int(trig[0]), int(trig[-1])
    return min(int(t[0]), int(trig[0])), max(int(t[-1]), int(trig[-1]))


def _spans_range(spans: list[_Span]) -> list[int] | None:
    """[earliest t_lo_us, latest t_hi_us] over the spans that have them (the bounds of the true times)."""
    if not spans:
        return None
    lows = [s.t_lo_us for s in spans if s.t_lo_us >= 0]
    highs = [s.t_hi_us for s in spans if s.t_hi_us >= 0]
    return [min(lows) if lows else -1, max(highs) if highs else -1]
