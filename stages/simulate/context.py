"""Shared state of one simulation run: preset, time span, trajectory, Teensy edges, clocks, recorder, truth."""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from pipeline.shards import ShardWriter
from schemas.rig import PpsProtocol
from stages.simulate.clocks import DeviceClock, host_record_latency_ns
from stages.simulate.faults import FaultPlan
from stages.simulate.presets import Preset
from stages.simulate.recorder import Recorder
from stages.simulate.teensy import LineEdges
from stages.simulate.trajectory import Trajectory

DELIVERY_GAP_NS = 20_000  # messages queued behind a stall reach the recorder this far apart


@dataclass
class SimContext:
    """Everything the sensor publishers share. Times are main-clock int64 ns unless named `_dev_`."""

    preset: Preset
    seed: int
    t_start_ns: int
    t_end_ns: int
    trajectory: Trajectory
    edges: dict[str, LineEdges]
    clocks: dict[str, DeviceClock]
    recorder: Recorder
    truth: ShardWriter
    faults: FaultPlan
    protocol: PpsProtocol = field(default_factory=PpsProtocol)
    _rngs: dict[str, np.random.Generator] = field(default_factory=dict)
    _last_record: dict[str, int] = field(default_factory=dict)

    @property
    def host(self) -> DeviceClock:
        """The host (OS) clock, Unix-epoch ns."""
        return self.clocks["host"]

    def rng(self, name: str) -> np.random.Generator:
        """A generator private to `name`, seeded from (seed, name): streams do not perturb each other."""
        if name not in self._rngs:
            self._rngs[name] = np.random.default_rng([self.seed, zlib.crc32(name.encode())])
        return self._rngs[name]

    def record_ns(self, t_ns: np.ndarray, name: str) -> np.ndarray:
        """Bag record times (host clock, int64 ns) of data of driver `name` available at main times `t_ns`
        (increasing), with the host's heavy-tailed latency.

        A driver delivers in order (one socket/serial queue): a stall delays every later message of that
        driver too, and messages queued behind it arrive `DELIVERY_GAP_NS` apart, so record times strictly
        increase within `name` (across calls too).
        """
        t = np.asarray(t_ns, dtype=np.int64)
        record = self.host.to_device(t) + host_record_latency_ns(t.size, self.rng(f"latency/{name}"))
        if record.size:
            last = self._last_record.get(name)
            if last is not None:
                record[0] = max(record[0], last + DELIVERY_GAP_NS)
            ramp = np.arange(record.size, dtype=np.int64) * DELIVERY_GAP_NS
            record = np.maximum.accumulate(record - ramp) + ramp
            self._last_record[name] = int(record[-1])
        return record

