"""VectorNav VN-100 publisher: `/vectornav/imu` (sensor_msgs/Imu) and `/vectornav/raw/time` (TimeGroup) at 400 Hz.

Samples are uniform in the IMU's own clock (`timestartup`, ns since boot). The SyncIn input (the Teensy IMU line)
resets `timesyncin` at every rising edge, captured with the IMU clock's jitter; before the first edge
`timesyncin` equals `timestartup` and `syncincnt` is 0 (assumption: the VN reports time since boot then).
Header stamps are the host time of the sample plus the driver's mean latency (3 ms, the EMA-adjusted stamp);
record times add the host's heavy-tailed latency. Both messages of one sample share stamp and record time.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from schemas.units import NS_PER_S
from stages.simulate.context import SimContext
from stages.simulate.imu import ImuModel
from stages.simulate.messages import MessageFactory

IMU_TOPIC = "/vectornav/imu"
TIME_TOPIC = "/vectornav/raw/time"
DRIVER_STAMP_LATENCY_NS = 3_000_000
TIMEGROUP_FIELDS = 0x0101  # TIMESTARTUP | TIMESYNCIN

TRUTH_SCHEMA = pa.schema(
    [("t_ns", pa.int64()), ("t_dev_ns", pa.int64()), ("recorded", pa.bool_())]
    + [(f"{q}_{a}", pa.float64()) for q in ("accel_true_mps2", "gyro_true_radps", "accel_mps2", "gyro_radps",
                                             "accel_bias_mps2", "gyro_bias_radps") for a in "xyz"]
)


class VectorNavPublisher:
    """Publishes the IMU window by window (`publish(t0_ns, t1_ns)`, windows contiguous and increasing)."""

    def __init__(self, ctx: SimContext, msgs: MessageFactory) -> None:
        self.ctx, self.msgs = ctx, msgs
        self.clock = ctx.clocks["imu"]
        self.period_ns = int(round(NS_PER_S / ctx.preset.imu_rate_hz))
        self.model = ImuModel(ctx.trajectory, ctx.preset.imu_rate_hz, ctx.rng("imu/noise"))
        self.dev0_ns = int(self.clock.to_device(np.array([ctx.t_start_ns]))[0])
        self.edge_dev_ns = np.sort(self.clock.observe_edges(ctx.edges["IMU"].rise_ns, ctx.rng("imu/syncin")))
        self.next_index = 0
        ctx.recorder.bag.add_topic(IMU_TOPIC, "sensor_msgs/msg/Imu")
        ctx.recorder.bag.add_topic(TIME_TOPIC, "vectornav_msgs/msg/TimeGroup")
        self.truth = ctx.truth.table("truth/imu", TRUTH_SCHEMA)

    def publish(self, t0_ns: int, t1_ns: int) -> None:
        """All samples whose main time falls before `t1_ns` (from where the previous window stopped)."""
        end_dev = int(self.clock.to_device(np.array([t1_ns]))[0])
        stop = max(self.next_index, (end_dev - self.dev0_ns) // self.period_ns + 1)
        k = np.arange(self.next_index, stop, dtype=np.int64)
        self.next_index = int(stop)
        t_dev = self.dev0_ns + k * self.period_ns
        t_dev = t_dev[self.clock.to_main(t_dev) < t1_ns]
        if t_dev.size == 0:
            return
        self.next_index = int(k[0] + t_dev.size)
        t_ns = self.clock.to_main(t_dev)
        s = self.model.sample(t_ns)
        j = np.searchsorted(self.edge_dev_ns, t_dev, side="right") - 1
        syncin = np.where(j >= 0, t_dev - self.edge_dev_ns[np.maximum(j, 0)], t_dev)
        count = (j + 1).astype(np.int64)
        record = self.ctx.record_ns(t_ns, "vectornav")
        header_ns = self.ctx.host.to_device(t_ns) + DRIVER_STAMP_LATENCY_NS
        keep_imu = self.ctx.faults.keep_mask(IMU_TOPIC, t_dev.size)
        for i in range(t_dev.size):
            header = self.msgs.header(int(header_ns[i]), "vectornav")
            if keep_imu[i]:
                self.ctx.recorder.add(IMU_TOPIC, record[i], self.msgs.imu(header, s.gyro_radps[i], s.accel_mps2[i]))
            self.ctx.recorder.add(
                TIME_TOPIC, record[i],
                self.msgs.timegroup(header, TIMEGROUP_FIELDS, int(t_dev[i]), int(syncin[i]), int(count[i])),
            )
        if not keep_imu.all():
            self.ctx.faults.note("dropped_messages", **{IMU_TOPIC: t_ns[~keep_imu].tolist()})
        cols = {"t_ns": t_ns, "t_dev_ns": t_dev, "recorded": keep_imu}
        for name, arr in (("accel_true_mps2", s.accel_true_mps2), ("gyro_true_radps", s.gyro_true_radps),
                          ("accel_mps2", s.accel_mps2), ("gyro_radps", s.gyro_radps),
                          ("accel_bias_mps2", s.accel_bias_mps2), ("gyro_bias_radps", s.gyro_bias_radps)):
            for a, axis in enumerate("xyz"):
                cols[f"{name}_{axis}"] = arr[:, a]
        self.truth.append(cols)
