"""Event camera publisher (SilkyEvCam, Prophesee EVT3): `/<name>/events` EventPacket messages.

Device time is the sensor's µs counter, which starts when streaming starts: the preset's clock offset puts it at
~10 s at the start of the recording, so the 24-bit (16.78 s) TIME_HIGH rollover happens inside a mini recording.
The Teensy EVENT line drives the trigger input, which is inverted (as the reference pipeline found on the real
cameras): a rising edge on the line is recorded as EXT_TRIGGER edge value 0, a falling edge as 1; channel id 0.
Edges are captured with the camera clock's jitter. CD events come from the ESIM model on renders at
`preset.event_render_hz`; main-time events are mapped to device ns and floored to whole µs.
The word stream is cut into packets every `preset.event_packet_period_us` of sensor time (the driver's time
threshold); a packet's header stamp is the host time of its last word plus 0.5 ms.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from schemas.units import NS_PER_S
from stages.simulate.context import SimContext
from stages.simulate.events import EventSimulator, log_intensity
from stages.simulate.evt3_encoder import (
    CODE_TIME_HIGH,
    corrupt_time_high,
    encode_evt3,
    split_packets,
    word_times_us,
)
from stages.simulate.messages import MessageFactory
from stages.simulate.presets import CameraSpec
from stages.simulate.scene import Scene

DRIVER_LATENCY_NS = 500_000
TIME_ROLLOVER_US = 1 << 24
EDGE_VALUE_RISE, EDGE_VALUE_FALL = 0, 1

CD_TRUTH = pa.schema(
    [("t_ns", pa.int64()), ("t_us", pa.int64()), ("x", pa.uint16()), ("y", pa.uint16()), ("p", pa.uint8()),
     ("is_noise", pa.bool_())]
)
TRIGGER_TRUTH = pa.schema(
    [("t_ns", pa.int64()), ("t_us", pa.int64()), ("edge", pa.uint8()), ("id", pa.uint8()), ("second", pa.int64()),
     ("k", pa.int8())]
)


class EventCameraPublisher:
    """One event camera; without a scene its packets hold only triggers and TIME_HIGH words (sync preset)."""

    def __init__(self, ctx: SimContext, msgs: MessageFactory, spec: CameraSpec, scene: Scene | None,
                 corrupt: bool) -> None:
        self.ctx, self.msgs, self.spec = ctx, msgs, spec
        self.render = render = scene.camera_renderer(spec) if scene is not None else None
        self.clock = ctx.clocks[spec.name]
        self.topic = f"/{spec.name}/events"
        ctx.recorder.bag.add_topic(self.topic, "event_camera_msgs/msg/EventPacket")
        self.esim = EventSimulator(spec.width, spec.height, ctx.rng(f"{spec.name}/esim")) if render else None
        self.render_period_ns = int(round(NS_PER_S / ctx.preset.event_render_hz)) if render else 0
        self.next_render_ns = ctx.t_start_ns
        self.triggers_from_ns = ctx.t_start_ns
        self.seq = 0
        self.last_t_us: int | None = None  # sensor time of the last word written (the stream continues there)
        # A streaming sensor repeats TIME_HIGH every few µs; a trigger-only stream (sync preset, no CD events)
        # sends one per 4.096 ms tick, which keeps 20-minute sync recordings small.
        self.time_high_period_us = 16 if render is not None else 4096
        self.corrupt_span_ns = (ctx.faults.t_mid_ns, ctx.faults.t_mid_ns + 500_000_000) if corrupt else None
        self.cd_truth = ctx.truth.table(f"truth/{spec.name}/cd", CD_TRUTH)
        self.trigger_truth = ctx.truth.table(f"truth/{spec.name}/trigger", TRIGGER_TRUTH)
        self._trigger_rng = ctx.rng(f"{spec.name}/trigger")

    def _triggers(self, t0_ns: int, t1_ns: int) -> dict[str, np.ndarray]:
        edges = self.ctx.edges["EVENT"]
        t = np.concatenate([edges.rise_ns, edges.fall_ns])
        value = np.concatenate([np.full(edges.rise_ns.size, EDGE_VALUE_RISE), np.full(edges.fall_ns.size,
                                                                                      EDGE_VALUE_FALL)])
        second = np.concatenate([edges.second, edges.second])
        k = np.concatenate([edges.k, edges.k])
        sel = (t >= t0_ns) & (t < t1_ns)
        order = np.argsort(t[sel], kind="stable")
        t, value, second, k = t[sel][order], value[sel][order], second[sel][order], k[sel][order]
        t_us = self.clock.observe_edges(t, self._trigger_rng) // 1000
        order = np.argsort(t_us, kind="stable")  # jitter may swap edges closer than it: keep sensor order
        return {"t_ns": t[order], "t_us": t_us[order], "edge": value[order].astype(np.uint8),
                "id": np.zeros(t.size, np.uint8), "second": second[order], "k": k[order]}

    def _events(self, t1_ns: int) -> dict[str, np.ndarray]:
        parts = []
        assert self.esim is not None and self.render is not None
        while self.next_render_ns < t1_ns:
            batch = self.esim.step(log_intensity(self.render(self.next_render_ns)), self.next_render_ns)
            if len(batch):
                parts.append(batch)
            self.next_render_ns += self.render_period_ns
        if not parts:
            return {k: np.empty(0, dt) for k, dt in (("t_ns", np.int64), ("x", np.uint16), ("y", np.uint16),
                                                      ("p", np.uint8), ("is_noise", bool))}
        cols = {name: np.concatenate([getattr(b, name) for b in parts]) for name in ("t_ns", "x", "y", "p",
                                                                                      "is_noise")}
        return cols

    def publish(self, t0_ns: int, t1_ns: int) -> None:
        """Events and triggers with main time in [t0_ns, t1_ns) (renders up to t1)."""
        if self.esim is not None:
            cd = self._events(t1_ns)
            cd["t_us"] = self.clock.to_device(cd["t_ns"]) // 1000
            # CD events are complete up to the last render; cut the triggers there too so that the word
            # stream stays time-ordered across windows.
            until_ns = self.next_render_ns - self.render_period_ns + 1
            trig = self._triggers(self.triggers_from_ns, until_ns)
            self.triggers_from_ns = until_ns
        else:
            trig = self._triggers(t0_ns, t1_ns)
            cd = {"t_ns": np.empty(0, np.int64), "t_us": np.empty(0, np.int64), "x": np.empty(0, np.uint16),
                  "y": np.empty(0, np.uint16), "p": np.empty(0, np.uint8), "is_noise": np.empty(0, bool)}
        words = encode_evt3(cd["t_us"], cd["x"], cd["y"], cd["p"], trig["t_us"], trig["edge"], trig["id"],
                            time_high_period_us=self.time_high_period_us, t_from_us=self.last_t_us)
        if words.size == 0:
            return
        word_t_us = self._word_times(words, cd["t_us"], trig["t_us"])
        self.last_t_us = int(word_t_us[-1])
        words = self._maybe_corrupt(words, word_t_us)
        packets = split_packets(words, word_t_us, self.ctx.preset.event_packet_period_us)
        ends = np.cumsum([p.size for p in packets]) - 1
        end_t_ns = self.clock.to_main(word_t_us[ends] * 1000)
        stamps = self.ctx.host.to_device(end_t_ns) + DRIVER_LATENCY_NS
        record = self.ctx.record_ns(end_t_ns, self.spec.name)
        for pkt, stamp_ns, rec in zip(packets, stamps, record, strict=True):
            header = self.msgs.header(int(stamp_ns), self.spec.name)
            msg = self.msgs.event_packet(header, self.spec.width, self.spec.height, self.seq, pkt)
            self.ctx.recorder.add(self.topic, int(rec), msg)
            self.seq += 1
        self.cd_truth.append(cd)
        self.trigger_truth.append(trig)

    def _word_times(self, words: np.ndarray, cd_t_us: np.ndarray, trig_t_us: np.ndarray) -> np.ndarray:
        """Absolute sensor time (int64 µs) in force at each word of this window's stream.

        `word_times_us` counts rollovers from the first TIME_HIGH it sees, so the epoch is restored from a known
        time: the previous window's last word (the stream continues from its TIME_HIGH state), or, for the first
        window, the first input time (that window starts with a TIME_HIGH at most one slot before it).
        """
        if self.last_t_us is None:
            t_first = int(min(cd_t_us[:1].tolist() + trig_t_us[:1].tolist()))
            word_t_us = word_times_us(words)
            return word_t_us + (t_first - int(word_t_us[0])) // TIME_ROLLOVER_US * TIME_ROLLOVER_US
        state = np.array([(CODE_TIME_HIGH << 12) | ((self.last_t_us >> 12) & 0xFFF)], dtype=np.uint16)
        word_t_us = word_times_us(np.concatenate([state, words]))
        return word_t_us[1:] + (self.last_t_us - int(word_t_us[0])) // TIME_ROLLOVER_US * TIME_ROLLOVER_US

    def _maybe_corrupt(self, words: np.ndarray, word_t_us: np.ndarray) -> np.ndarray:
        if self.corrupt_span_ns is None:
            return words
        span_us = self.clock.to_device(np.array(self.corrupt_span_ns)) // 1000
        inside = np.flatnonzero((word_t_us >= span_us[0]) & (word_t_us < span_us[1]))
        if inside.size == 0:
            return words
        start, n = int(inside[0]), int(inside[-1] - inside[0] + 1)
        self.ctx.faults.note("evt3_time_high_corruption", camera=self.spec.name, t_us_range=[int(span_us[0]),
                             int(span_us[1])], t_ns_range=list(self.corrupt_span_ns), words=[[start, n]])
        return corrupt_time_high(words, self.ctx.rng(f"{self.spec.name}/corrupt"), start, n)
