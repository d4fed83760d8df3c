"""Restore the sensor order of one topic's messages from the bag's record order, within a time window.

Bags are written in record (arrival) order. When per-message host latency varies more than the message period,
consecutive messages of one topic can be recorded out of order (the simulator does this; so can a recorder
with several callback threads). Sensor streams must be decoded in sensor order: an EVT3 decoder fed packets out
of order sees time jump back and forth, an HEVC stream loses its references, Ouster packets arrive "late".

`ReorderBuffer` holds messages in a heap keyed by a sensor-order key (EventPacket.seq, FFMPEGPacket.pts,
header stamp, ...) and releases the smallest key once the message is older than `window_ns` of record time
behind the newest one, or when more than `max_items` are held; `drain` releases the rest. A message that
arrives after a larger key was already released cannot be put back in place: it is released at once and
counted as `late`. `reordered` counts messages that arrived after one with a larger key and were put back.
The stage sets `window_ns` and `max_items` from `DecodeParams` (`reorder_window_ns`, `reorder_max_messages`).
"""

from __future__ import annotations

import heapq
from typing import Any

from stages.decode.params import DecodeParams

_DEFAULTS = DecodeParams()


class ReorderBuffer:
    """Sensor-order release of (key, record time, item) triples; see the module docstring."""

    def __init__(self, window_ns: int = _DEFAULTS.reorder_window_ns,
                 max_items: int = _DEFAULTS.reorder_max_messages) -> None:
        self.window_ns = window_ns
        self.max_items = max_items
        self.reordered = 0
        self.late = 0
        self._heap: list[tuple[int, int, int, Any]] = []  # (key, arrival, record time, item)
        self._arrivals = 0
        self._max_key: int | None = None
        self._released_key: int | None = None
        self._newest_ns: int | None = None

    def push(self, key: int | None, log_time_ns: int, item: Any) -> list[Any]:
        """Add one item (key None: keep its arrival position); returns the items now released, in order."""
        if key is None:
            key = self._max_key if self._max_key is not None else 0
        self._newest_ns = log_time_ns if self._newest_ns is None else max(self._newest_ns, log_time_ns)
        out = []
        if self._released_key is not None and key < self._released_key:
            self.late += 1
            out.append(item)
        else:
            if self._max_key is not None and key < self._max_key:
                self.reordered += 1
            self._max_key = key if self._max_key is None else max(self._max_key, key)
            heapq.heappush(self._heap, (key, self._arrivals, log_time_ns, item))
            self._arrivals += 1
        horizon = self._newest_ns - self.window_ns
        while self._heap and (len(self._heap) > self.max_items or self._heap[0][2] < horizon):
            out.append(self._pop())
        return out

    def drain(self) -> list[Any]:
        """Release everything still held, in key order."""
        return [self._pop() for _ in range(len(self._heap))]

    def _pop(self) -> Any:
        key, _, _, item = heapq.heappop(self._heap)
        self._released_key = key
        return item
