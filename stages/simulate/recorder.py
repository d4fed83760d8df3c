"""Time-ordered bag recording for the simulator.

Sensors produce messages window by window, each with its bag record time (host clock, with latency). A real
recorder writes in arrival order, so the `Recorder` holds messages in a heap and writes every message whose
record time is older than the flush horizon; the horizon trails the simulated window by more than the largest
host latency, so the bag is written in record-time order with bounded memory.
"""

from __future__ import annotations

import heapq
from typing import Any

from pipeline.bags import BagWriter


class Recorder:
    """Orders messages by record time (then by arrival sequence, for determinism) before writing them."""

    def __init__(self, bag: BagWriter) -> None:
        self.bag = bag
        self._heap: list[tuple[int, int, str, Any]] = []
        self._seq = 0
        self.counts: dict[str, int] = {}

    def add(self, topic: str, record_ns: int, msg: Any) -> None:
        """Queue a message object for `topic` recorded at host time `record_ns`."""
        heapq.heappush(self._heap, (int(record_ns), self._seq, topic, msg))
        self._seq += 1

    def flush(self, before_ns: int | None = None) -> None:
        """Write every queued message recorded before `before_ns` (all of them when None)."""
        while self._heap and (before_ns is None or self._heap[0][0] < before_ns):
            record_ns, _, topic, msg = heapq.heappop(self._heap)
            self.bag.write(topic, record_ns, msg)
            self.counts[topic] = self.counts.get(topic, 0) + 1
