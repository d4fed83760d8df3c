"""Shared state of one simulation run: preset, time span, trajectory, Teensy edges, clocks, recorder, truth, and
the sampling schedules every publisher and truth writer reads (`stages.simulate.schedule`, decided once)."""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from pipeline.shards import ShardWriter
from schemas.rig import PpsProtocol
from schemas.units import NS_PER_S
from stages.simulate.clocks import DeviceClock, host_record_latency_ns
from stages.simulate.faults import FaultPlan
from stages.simulate.presets import Preset
from stages.simulate.recorder import Recorder
from stages.simulate.schedule import FrameSchedule, LidarSchedule, depth_truth_frames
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
    _frames: dict[str, FrameSchedule] = field(default_factory=dict)

    @property
    def host(self) -> DeviceClock:
        """The host (OS) clock, Unix-epoch ns."""
        return self.clocks["host"]

    def rng(self, name: str) -> np.random.Generator:
        """A generator private to `name`, seeded from (seed, name): streams do not perturb each other."""
        if name not in self._rngs:
            self._rngs[name] = np.random.default_rng([self.seed, zlib.crc32(name.encode())])
        return self._rngs[name]

    @cached_property
    def lidar_schedule(self) -> LidarSchedule:
        """The Ouster's scan times for the whole recording (phase from `rng("lidar/phase")`, drawn once)."""
        spec = self.preset.lidar
        return LidarSchedule.draw(self.t_start_ns, self.t_end_ns, spec.cols, spec.rate_hz, self.rng("lidar/phase"))

    def camera_frames(self, name: str) -> FrameSchedule:
        """Every frame of FLIR camera `name` (RGB_L triggers, exposure phase from `rng("<name>/exposure")`)."""
        if name not in self._frames:
            phase = float(self.rng(f"{name}/exposure").uniform(0, 2 * np.pi))
            self._frames[name] = FrameSchedule(self.edges["RGB_L"].rise_ns, self.t_start_ns, phase,
                                               NS_PER_S // self.protocol.trigger_hz)
        return self._frames[name]

    @cached_property
    def last_measurement_ns(self) -> int:
        """Main time of the latest sample any sensor takes (int64 ns): a scan that starts before `t_end_ns`
        fires its columns after it, a frame triggered before it is exposed after it. Truth covers up to here."""
        ends = [self.t_end_ns]
        if self.lidar_schedule.start_ns.size:
            ends.append(int(self.lidar_schedule.end_ns[-1]))
        for spec in self.preset.rgb_cameras:
            frames = self.camera_frames(spec.name)
            if frames.trigger_ns.size:
                ends.append(int(frames.trigger_ns[-1] + frames.exposure_us[-1] * 1000))
        return max(ends)

    @cached_property
    def depth_truth_frames(self) -> np.ndarray:
        """Sorted int64 indices of the left RGB camera's frames that get depth/flow truth (empty when none is
        written): the frame nearest each scan end (`schedule.depth_truth_frames`)."""
        if not self.preset.writes_depth_truth:
            return np.empty(0, dtype=np.int64)
        return depth_truth_frames(self.lidar_schedule, self.camera_frames(self.preset.left_rgb_camera.name))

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

