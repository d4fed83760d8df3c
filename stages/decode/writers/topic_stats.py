"""Per-topic bookkeeping of the decode stage: counts, record-time range, rate, gaps and skipped messages.

`GapCounter` finds gaps in one int64 series with bounded memory, in one of two modes:

- ``"sequence"``: a counter that should step by 1 (EventPacket.seq, FFMPEGPacket.pts); a step of d > 1 is a gap
  of d - 1 missing messages; a step <= 0 is counted as a backward step.
- ``"time"``: stamps (int64 ns) of a periodic stream. The period is the median of the first `warmup` positive
  intervals; after that an interval dt > `factor` (default 1.5) periods is a gap of round(dt / period) - 1
  missing messages.
  Only a stream that is periodic (IMU, GPS, camera meta) gives meaningful numbers; multiplexed streams (CAN)
  and bursty ones are tracked without gaps.

Messages missing before the first or after the last received one cannot be seen by either mode. The first
`max_listed` gaps (and, in `TopicLog`, skipped-message indices) are listed; the counters keep counting. Defaults
of these settings: `DecodeParams`.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from schemas.units import NS_PER_S
from stages.decode.params import DecodeParams

_DEFAULTS = DecodeParams()
GapMode = Literal["sequence", "time"]


class GapCounter:
    """Gaps in one series (see the module docstring); feed values in record order with `add`."""

    def __init__(self, mode: GapMode, warmup: int = _DEFAULTS.gap_warmup_intervals,
                 factor: float = _DEFAULTS.gap_factor, max_listed: int = _DEFAULTS.max_listed_per_topic) -> None:
        self.mode = mode
        self.warmup = warmup
        self.factor = factor
        self.max_listed = max_listed
        self.period: float | None = 1.0 if mode == "sequence" else None
        self.n_gaps = 0
        self.n_missing = 0
        self.n_backward = 0
        self.listed: list[list[int]] = []  # [value before, value after, missing]
        self._warm: list[int] = []
        self._last: int | None = None

    def add(self, value: int) -> None:
        """Take the next value of the series."""
        if self.period is None:
            self._warm.append(value)
            if len(self._warm) > self.warmup:
                self._settle()
            return
        self._step(value)

    def _settle(self) -> None:
        """Fix the period from the warm-up values and replay them."""
        warm, self._warm = self._warm, []
        steps = np.diff(np.asarray(warm, dtype=np.int64))
        positive = steps[steps > 0]
        self.period = float(np.median(positive)) if positive.size else 0.0
        for value in warm:
            self._step(value)

    def _step(self, value: int) -> None:
        last, self._last = self._last, value
        if last is None:
            return
        step = value - last
        if step <= 0 and not (self.mode == "time" and step == 0):
            self.n_backward += 1
            return
        assert self.period is not None
        if self.mode == "sequence":
            missing = step - 1
        elif self.period <= 0 or step <= self.factor * self.period:
            missing = 0
        else:
            missing = max(1, int(round(step / self.period)) - 1)
        if missing > 0:
            self.n_gaps += 1
            self.n_missing += missing
            if len(self.listed) < self.max_listed:
                self.listed.append([last, value, missing])

    def info(self) -> dict[str, Any]:
        """JSON-able summary: mode, period, gap count, missing messages, backward steps, first gaps."""
        if self.period is None and len(self._warm) >= 3:
            self._settle()
        period = None if self.period is None else (int(round(self.period)) if self.mode == "time" else 1)
        return {"mode": self.mode, "period": period, "gaps": self.n_gaps, "missing": self.n_missing,
                "backward_steps": self.n_backward, "listed": self.listed}


class TopicLog:
    """Bookkeeping of one topic: message count, record-time range, gaps, and skipped messages by reason.

    `params` gives the gap-counting settings and the listing limit (`DecodeParams` defaults when omitted).
    """

    def __init__(self, topic: str, msgtype: str, table: str | None, gaps: GapMode | None,
                 params: DecodeParams = _DEFAULTS) -> None:
        self.topic = topic
        self.msgtype = msgtype
        self.table = table
        self.messages = 0
        self.first_log_ns: int | None = None
        self.last_log_ns: int | None = None
        self.max_listed = params.max_listed_per_topic
        self.gaps = GapCounter(gaps, params.gap_warmup_intervals, params.gap_factor,
                               params.max_listed_per_topic) if gaps else None
        self.skipped: dict[str, dict[str, Any]] = {}

    def seen(self, log_time_ns: int, gap_value: int | None = None) -> None:
        """Count one message recorded at `log_time_ns`; `gap_value` feeds the gap counter."""
        self.messages += 1
        if self.first_log_ns is None or self.last_log_ns is None:
            self.first_log_ns = self.last_log_ns = log_time_ns
        elif log_time_ns > self.last_log_ns:  # (comparisons: min/max calls cost a tenth of a us per message)
            self.last_log_ns = log_time_ns
        elif log_time_ns < self.first_log_ns:
            self.first_log_ns = log_time_ns
        if self.gaps is not None and gap_value is not None:
            self.gaps.add(gap_value)

    def skip(self, reason: str, index: int, detail: str | None = None) -> None:
        """Record that message `index` of this topic was skipped for `reason`."""
        entry = self.skipped.setdefault(reason, {"count": 0, "indices": []})
        entry["count"] += 1
        if len(entry["indices"]) < self.max_listed:
            entry["indices"].append(index)
        if detail and "first_detail" not in entry:
            entry["first_detail"] = detail

    @property
    def n_skipped(self) -> int:
        """Messages skipped for any reason."""
        return sum(e["count"] for e in self.skipped.values())

    def rate_hz(self) -> float | None:
        """Mean message rate over the record-time range."""
        if self.messages < 2 or self.first_log_ns is None or self.last_log_ns is None:
            return None
        span = self.last_log_ns - self.first_log_ns
        return (self.messages - 1) * NS_PER_S / span if span > 0 else None

    def info(self) -> dict[str, Any]:
        """JSON-able record of the topic for the manifest."""
        return {
            "msgtype": self.msgtype,
            "table": self.table,
            "messages": self.messages,
            "log_time_ns": [self.first_log_ns, self.last_log_ns],
            "rate_hz": self.rate_hz(),
            "gaps": self.gaps.info() if self.gaps is not None else None,
            "skipped": self.skipped,
        }
