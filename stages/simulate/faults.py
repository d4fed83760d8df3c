"""Opt-in faults of a simulated recording, each reproducing a failure seen on the real rig.

| name | what appears in the bag |
|---|---|
| `spurious_edges` | 3 extra 1 ms pulses on each of the EVENT, IMU and RGB_1HZ lines, at random times inside the low gap between two PPS pulses (seconds 7..): event cameras record extra EXT_TRIGGER edges, the VectorNav extra SyncIn resets, the FLIR frames an extra Line2 high |
| `missed_pps` | main second 8 has no PPS on any pulse line (and second block_s + 2 = 258, inside the second block's coded run, when the recording is that long); the 100 Hz trigger keeps running |
| `lidar_packet_loss` | 24 consecutive `/lidar_packets` messages are not recorded, starting mid-recording inside a scan (that scan is incomplete) |
| `dropped_messages` | 2 % of `/vectornav/imu` and of `/ublox_gps_node/fix` messages, chosen at random, are not recorded |
| `evt3_time_high_corruption` | on the first event camera, every TIME_HIGH word in a 0.5 s span from mid-recording carries a wrong value (the cold-camera failure in the paper); the CD events in that span are mis-timed for any decoder that trusts them |
| `truncated_final_chunk` | the MCAP file is cut in the middle of its last chunk (a recording that ended abruptly): no footer, the last chunk's messages are lost |
| `lidar_sync_unplugged` | the Ouster never sees a SYNC_PULSE_IN pulse (cable unplugged): its timestamps stay on the free-running oscillator for the whole recording and every `/ouster_time_status` poll says `sync_pulse_locked` false |

Exactly what each fault did (seconds, message indices, spans) is written to `truth/faults.json`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.errors import ConfigError
from schemas.units import NS_PER_S

FAULT_NAMES = (
    "spurious_edges",
    "missed_pps",
    "lidar_packet_loss",
    "dropped_messages",
    "evt3_time_high_corruption",
    "truncated_final_chunk",
    "lidar_sync_unplugged",
)
SPURIOUS_LINES = ("EVENT", "IMU", "RGB_1HZ")
MISSED_SECOND = 8  # in the first block, after its coded run
MISSED_AFTER_WRAP_S = 2  # and this many seconds into the second block (inside its coded run)
LIDAR_LOSS_PACKETS = 24
DROP_FRACTION = 0.02
DROP_TOPICS = ("/vectornav/imu", "/ublox_gps_node/fix")
CORRUPT_SPAN_NS = 500_000_000


def parse_faults(text: str | None) -> tuple[str, ...]:
    """`a,b` -> ("a", "b"); unknown names are an error listing the known ones."""
    names = tuple(n.strip() for n in (text or "").split(",") if n.strip())
    unknown = [n for n in names if n not in FAULT_NAMES]
    if unknown:
        raise ValueError(f"unknown fault {unknown[0]!r}; known faults: {', '.join(FAULT_NAMES)}")
    return names


@dataclass
class FaultPlan:
    """The concrete faults of one run, and the record of what they did (for truth/faults.json)."""

    names: tuple[str, ...]
    t_start_ns: int
    t_end_ns: int
    rng: np.random.Generator
    applied: dict[str, Any] = field(default_factory=dict)

    def __contains__(self, name: str) -> bool:
        return name in self.names

    @property
    def t_mid_ns(self) -> int:
        """Middle of the recording (main ns)."""
        return (self.t_start_ns + self.t_end_ns) // 2

    def missed_seconds(self, block_s: int = 256) -> list[int]:
        """Main seconds whose PPS never comes (`block_s`: the coded-PPS block length, `PpsProtocol.block_s`)."""
        if "missed_pps" not in self:
            return []
        last_s = self.t_end_ns // NS_PER_S - 1
        seconds = [s for s in (MISSED_SECOND, block_s + MISSED_AFTER_WRAP_S) if s <= last_s]
        self.applied["missed_pps"] = {"seconds": seconds}
        return seconds

    def spurious_rises_ns(self) -> dict[str, np.ndarray]:
        """Per line, rise times of spurious 1 ms pulses, inside the plain low gap (150..950 ms after a PPS)."""
        if "spurious_edges" not in self:
            return {}
        first_s, last_s = 7, self.t_end_ns // NS_PER_S - 2
        if last_s < first_s:
            raise ConfigError(
                "fault spurious_edges needs a recording that reaches main second 9 (the recording starts 3 s "
                "before second 0): use --duration 13 or longer, or drop the fault"
            )
        out = {}
        for line in SPURIOUS_LINES:
            seconds = np.sort(self.rng.choice(np.arange(first_s, last_s + 1), size=3, replace=last_s - first_s < 2))
            offsets = self.rng.integers(150_000_000, 950_000_000, size=3)
            out[line] = (seconds * NS_PER_S + offsets).astype(np.int64)
        self.applied["spurious_edges"] = {line: t.tolist() for line, t in out.items()}
        return out

    def keep_mask(self, topic: str, n: int) -> np.ndarray:
        """(n,) bool: which of `n` messages of `topic` are recorded under `dropped_messages`."""
        keep = np.ones(n, dtype=bool)
        if "dropped_messages" in self and topic in DROP_TOPICS and n:
            keep = self.rng.random(n) >= DROP_FRACTION
        return keep

    def note(self, name: str, **facts: Any) -> None:
        """Record facts about an applied fault (appends to lists for repeated notes)."""
        entry = self.applied.setdefault(name, {})
        for key, value in facts.items():
            if isinstance(value, list) and isinstance(entry.get(key), list):
                entry[key].extend(value)
            else:
                entry[key] = value
