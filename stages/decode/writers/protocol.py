"""The protocol every stream writer of the decode stage follows (`StreamHandler`), the report it hands back,
the stand-in for a stream that cannot be decoded, and the ROS time helper the writers share."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from schemas.units import NS_PER_S
from stages.decode.params import DecodeParams
from stages.decode.writers.topic_stats import TopicLog


def stamp_ns(stamp: Any) -> int:
    """int64 ns of a builtin_interfaces/Time (sec, nanosec) message."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


@dataclass
class StreamReport:
    """What a writer hands back at the end: manifest counts and info of its stream (merged per stream)."""

    counts: dict[str, int] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


class StreamHandler(Protocol):
    """A writer of one output stream, fed the deserialised messages of its topics in record order."""

    stream: str

    def order_key(self, topic: str, msg: Any) -> int | None:
        """Sensor-order key of a message (seq, pts, stamp); None keeps its record-order position."""

    def add(self, topic: str, index: int, log_time_ns: int, msg: Any) -> None:
        """Decode message `index` of `topic` (recorded at `log_time_ns`, int64 ns) into the stream."""

    def skip(self, topic: str, index: int, log_time_ns: int, reason: str, detail: str) -> None:
        """Count message `index` of `topic` as skipped (e.g. it could not be deserialised)."""

    def finish(self) -> StreamReport:
        """Flush everything, register files, and return the stream's counts and info."""


class SkippedStream:
    """Stands in for a stream that cannot be decoded at all (e.g. LiDAR without metadata): counts and skips."""

    def __init__(self, stream: str, reason: str, detail: str, params: DecodeParams) -> None:
        self.stream = stream
        self.reason = reason
        self.detail = detail
        self.params = params
        self.logs: dict[str, TopicLog] = {}

    def topic_log(self, topic: str, msgtype: str) -> None:
        """Start the bookkeeping of one input topic."""
        self.logs.setdefault(topic, TopicLog(topic, msgtype, None, gaps=None, params=self.params))

    def order_key(self, topic: str, msg: Any) -> int | None:
        """No order: messages are only counted."""
        return None

    def add(self, topic: str, index: int, log_time_ns: int, msg: Any) -> None:
        """Count the message as skipped for the stream's reason."""
        self.skip(topic, index, log_time_ns, self.reason, self.detail)

    def skip(self, topic: str, index: int, log_time_ns: int, reason: str, detail: str) -> None:
        """Count the message as skipped."""
        log = self.logs[topic]
        log.seen(log_time_ns)
        log.skip(reason, index, detail)

    def finish(self) -> StreamReport:
        """Report the skipped messages and why."""
        skipped = sum(log.n_skipped for log in self.logs.values())
        return StreamReport({"skipped_messages": skipped},
                            {"topics": {t: log.info() for t, log in self.logs.items()},
                             "not_decoded": f"{self.reason}: {self.detail}"})
