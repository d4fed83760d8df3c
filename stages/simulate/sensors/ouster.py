"""Ouster OS1 publisher: `/ouster_time_status` always; `/lidar_packets` (RNG19_RFL8_SIG16_NIR16) when rendering.

Timestamps follow the SYNC_PULSE_IN model of `clocks.PulseLockedClock`: the oscillator runs free until the first
LIDAR-line pulse (detected with the lidar clock's jitter), then snaps to whole seconds at every pulse. Scans
start every 100 ms of main time (random phase; the run's `SimContext.lidar_schedule`, which the depth-truth
writer reads too); each column is rendered at its own firing time, its ranges with
the preset's measurement noise (`presets.LidarNoise`; truth keeps the exact range). A packet (16
columns) is recorded at the host time of its last column plus host latency. The HTTP time-status poller loops
with a `preset.time_status_period_s` sleep plus 0-5 ms of request time; its `stamp` is the host time when the
answer arrives.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa

from schemas.units import NS_PER_S
from stages.simulate.clocks import DeviceClock, PulseLockedClock
from stages.simulate.context import SimContext
from stages.simulate.faults import LIDAR_LOSS_PACKETS
from stages.simulate.lidar import LidarRays, ouster_metadata_json, render_scan, scan_packets
from stages.simulate.messages import MessageFactory
from stages.simulate.rig_geometry import BODY_T_LIDAR
from stages.simulate.scene import Scene

PACKET_TOPIC = "/lidar_packets"
STATUS_TOPIC = "/ouster_time_status"

SCAN_INDEX = pa.schema([("frame_id", pa.int64()), ("first_column_t_ns", pa.int64()),
                        ("last_column_t_ns", pa.int64()), ("packets", pa.int64()), ("packets_recorded", pa.int64())])
STATUS_TRUTH = pa.schema([("t_ns", pa.int64()), ("timestamp_time_ns", pa.int64()), ("locked", pa.bool_())])


class UnlockedClock:
    """The Ouster's timestamps when it never sees a sync pulse (`lidar_sync_unplugged`): the oscillator's."""

    second_offset = None
    lock_t_ns = None

    def __init__(self, oscillator: DeviceClock) -> None:
        self.oscillator = oscillator

    def to_device(self, t_ns: np.ndarray) -> np.ndarray:
        """Main-clock int64 ns -> Ouster timestamp int64 ns (free-running)."""
        return self.oscillator.to_device(t_ns)

    def time_status(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """TimeStatus of polls at main times `t_ns`: never locked."""
        t = np.asarray(t_ns, dtype=np.int64)
        return self.to_device(t), np.zeros(t.shape, dtype=bool)


class OusterPublisher:
    """The LiDAR and its time-status poller."""

    def __init__(self, ctx: SimContext, msgs: MessageFactory, scene: Scene | None) -> None:
        from ouster.sdk import core

        self.ctx, self.msgs, self.scene = ctx, msgs, scene
        spec = ctx.preset.lidar
        self.metadata_json = ouster_metadata_json(spec.rows, spec.cols, spec.rate_hz)
        self.info = core.SensorInfo(self.metadata_json)
        pulses = ctx.edges["LIDAR"]
        rng = ctx.rng("lidar/sync")
        detected = pulses.rise_ns + np.rint(rng.normal(0.0, ctx.clocks["lidar"].params.jitter_ns,
                                                       pulses.rise_ns.size)).astype(np.int64)
        real = pulses.k != -2  # a spurious pulse on the LIDAR line would also be detected (none are injected)
        if "lidar_sync_unplugged" in ctx.faults:
            real[:] = False
            ctx.faults.note("lidar_sync_unplugged", pulses_not_seen=int(pulses.rise_ns.size))
        self.clock: PulseLockedClock | UnlockedClock = (
            PulseLockedClock(ctx.clocks["lidar"], detected[real], pulses.second[real]) if real.any()
            else UnlockedClock(ctx.clocks["lidar"]))
        self.schedule = ctx.lidar_schedule
        self.period_ns = self.schedule.period_ns
        self.next_scan = 0
        self.frame_id = int(ctx.rng("lidar/frame_id").integers(0, 60000))
        self.next_poll_ns = ctx.t_start_ns
        self.diagnostics = 0
        self.packet_index = 0
        self.loss = None
        if "lidar_packet_loss" in ctx.faults and scene is not None:
            n_packets = spec.cols // self.info.format.columns_per_packet
            first = int((ctx.faults.t_mid_ns - ctx.t_start_ns) // self.period_ns) * n_packets + n_packets // 3
            self.loss = (first, first + LIDAR_LOSS_PACKETS)
        ctx.recorder.bag.add_topic(STATUS_TOPIC, "ouster_http_node/msg/TimeStatus")
        if scene is not None:
            ctx.recorder.bag.add_topic(PACKET_TOPIC, "ouster_sensor_msgs/msg/PacketMsg")
            self.rays = LidarRays.from_info(self.info)
            self.index = ctx.truth.table("truth/lidar/index", SCAN_INDEX)
        self.status_truth = ctx.truth.table("truth/lidar/time_status", STATUS_TRUTH)
        (ctx.truth.path / "truth" / "clocks").mkdir(parents=True, exist_ok=True)
        lock = {"locked": bool(real.any()), "second_offset": self.clock.second_offset,
                "lock_t_ns": self.clock.lock_t_ns, "pulse_detect_t_ns": detected[real].tolist(),
                "pulse_second": pulses.second[real].tolist()}
        ctx.truth.add_file("truth/clocks", "lidar_locked.json").write_text(json.dumps(lock))

    def publish(self, t0_ns: int, t1_ns: int) -> None:
        """Time-status polls and scans starting in [t0_ns, t1_ns)."""
        self._polls(t1_ns)
        if self.scene is None:
            return
        starts = self.schedule.start_ns
        while self.next_scan < starts.size and starts[self.next_scan] < t1_ns:
            self._scan(self.next_scan)
            self.next_scan += 1

    def _polls(self, t1_ns: int) -> None:
        rng = self.ctx.rng("lidar/poll")
        polls = []
        while self.next_poll_ns < t1_ns:
            polls.append(self.next_poll_ns)
            self.next_poll_ns += int(self.ctx.preset.time_status_period_s * NS_PER_S) + int(rng.integers(0, 5_000_000))
        if not polls:
            return
        t_ns = np.array(polls, dtype=np.int64)
        dev, locked = self.clock.time_status(t_ns)
        arrive = self.ctx.record_ns(t_ns, "lidar_http")
        for i in range(t_ns.size):
            self.diagnostics += 1
            msg = self.msgs.time_status(int(arrive[i]), int(dev[i]), bool(locked[i]), self.diagnostics)
            self.ctx.recorder.add(STATUS_TOPIC, int(arrive[i]) + 100_000, msg)
        self.status_truth.append({"t_ns": t_ns, "timestamp_time_ns": dev, "locked": locked})

    def _scan(self, scan: int) -> None:
        assert self.scene is not None
        col_t = self.schedule.column_times_ns(scan)
        col_dev = self.clock.to_device(col_t)
        frame, truth = render_scan(self.scene.world, self.info, BODY_T_LIDAR, self.ctx.trajectory, col_t, col_dev,
                                   self.frame_id, self.ctx.rng("lidar/noise"), rays=self.rays,
                                   noise=self.ctx.preset.lidar.noise)
        packets = scan_packets(self.info, frame)
        per = self.info.format.columns_per_packet
        last_col_t = col_t[per - 1::per]
        record = self.ctx.record_ns(last_col_t, "lidar")
        recorded = 0
        for j, buf in enumerate(packets):
            lost = self.loss is not None and self.loss[0] <= self.packet_index < self.loss[1]
            if lost:
                self.ctx.faults.note("lidar_packet_loss", frame_id=self.frame_id, packet_indices=[self.packet_index],
                                     column_t_ns=[int(last_col_t[j])])
            else:
                self.ctx.recorder.add(PACKET_TOPIC, int(record[j]), self.msgs.packet(buf))
                recorded += 1
            self.packet_index += 1
        self.ctx.truth.write_npz("truth/lidar/scans", f"scan_{self.frame_id:06d}", compressed=True,
                                 range_m=truth.range_m.astype(np.float32), range_mm=truth.range_mm,
                                 return_status=truth.return_status, column_t_ns=col_t,
                                 column_t_dev_ns=col_dev, frame_id=np.int64(self.frame_id),
                                 dynamic_mask=truth.is_dynamic)
        self.index.append({"frame_id": [self.frame_id], "first_column_t_ns": [col_t[0]],
                           "last_column_t_ns": [col_t[-1]], "packets": [len(packets)],
                           "packets_recorded": [recorded]})
        self.frame_id = (self.frame_id + 1) & 0xFFFF
