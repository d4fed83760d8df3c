"""FLIR Blackfly S publisher: `/cam_sync/<cam>/meta` (ImageMetaData) and, when rendering, HEVC `FFMPEGPacket`s.

Each rising edge of the Teensy's 100 Hz RGB_L line triggers a frame; the exposure starts at the edge. The
camera's chunk timestamp `camera_time` is the **end of exposure** in the camera clock (the convention of
`stages.clock_sync.pulses.flir_edges`): observed trigger edge (with the camera's jitter) + exposure time.
`line_status` is sampled at the end of exposure (ExposureEndLineStatusAll): bit 0 = Line0 (RGB_L trigger),
bit 2 = Line2 (RGB_1HZ, the coded PPS). Exposure follows a slow auto-exposure curve within 2-6 ms. Images are
rendered at mid-exposure. Header stamps are the host time at the end of exposure plus 1 ms (driver); record
times add the host latency (and, for video, the encoder's 2 ms). The frame times are the run's
`SimContext.camera_frames`, decided once for the whole recording (the depth-truth writer,
`stages.simulate.depth_truth`, reads the same).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from stages.simulate.context import SimContext
from stages.simulate.messages import MessageFactory
from stages.simulate.presets import CameraSpec
from stages.simulate.scene import Scene
from stages.simulate.teensy import LineEdges
from stages.simulate.video import FFMPEG_ENCODING, HevcEncoder, HevcPacket

DRIVER_LATENCY_NS = 1_000_000
ENCODE_LATENCY_NS = 2_000_000
LINE0_BIT, LINE2_BIT = 1 << 0, 1 << 2

FRAME_TRUTH = pa.schema(
    [
        ("frame", pa.int64()),
        ("t_trigger_ns", pa.int64()),  # main clock: exposure start
        ("t_mid_ns", pa.int64()),  # main clock: mid-exposure (render time)
        ("camera_time_ns", pa.int64()),  # camera clock: end of exposure, as recorded
        ("exposure_us", pa.int64()),
        ("line_status", pa.uint8()),
        ("header_stamp_ns", pa.int64()),
    ]
)


def line_high(edges: LineEdges, t_ns: np.ndarray) -> np.ndarray:
    """(N,) bool: is the line high at main times `t_ns`."""
    j = np.searchsorted(edges.rise_ns, t_ns, side="right") - 1
    ok = j >= 0
    return ok & (t_ns < edges.fall_ns[np.maximum(j, 0)])


class FlirPublisher:
    """One FLIR camera; without a scene only its meta messages are published (sync preset)."""

    def __init__(self, ctx: SimContext, msgs: MessageFactory, spec: CameraSpec, scene: Scene | None) -> None:
        self.ctx, self.msgs, self.spec, self.scene = ctx, msgs, spec, scene
        self.render = scene.camera_renderer(spec) if scene is not None else None
        self.clock = ctx.clocks[spec.name]
        self.rng = ctx.rng(f"{spec.name}/trigger")
        self.base = f"/cam_sync/{spec.name}"
        self.meta_topic = f"{self.base}/meta"
        self.video_topic = f"{self.base}/image_raw/ffmpeg"
        ctx.recorder.bag.add_topic(self.meta_topic, "flir_camera_msgs/msg/ImageMetaData")
        self.encoder = None
        if self.render is not None:
            ctx.recorder.bag.add_topic(self.video_topic, "ffmpeg_image_transport_msgs/msg/FFMPEGPacket")
            self.encoder = HevcEncoder(spec.width, spec.height, gop=15)
        self.frames = ctx.camera_frames(spec.name)
        self.frame = 0
        self.truth = ctx.truth.table(f"truth/{spec.name}/frames", FRAME_TRUTH)
        self._pending: dict[int, tuple[object, int]] = {}

    def publish(self, t0_ns: int, t1_ns: int) -> None:
        """Frames triggered in [t0_ns, t1_ns)."""
        trig = self.frames.trigger_ns
        sel = slice(int(np.searchsorted(trig, t0_ns)), int(np.searchsorted(trig, t1_ns)))
        t_trig = trig[sel]
        if t_trig.size == 0:
            return
        exp_us = self.frames.exposure_us[sel]
        t_end = t_trig + exp_us * 1000
        status = (np.where(line_high(self.ctx.edges["RGB_L"], t_end), LINE0_BIT, 0)
                  | np.where(line_high(self.ctx.edges["RGB_1HZ"], t_end), LINE2_BIT, 0)).astype(np.uint8)
        camera_time = self.clock.observe_edges(t_trig, self.rng) + exp_us * 1000
        stamp_ns = self.ctx.host.to_device(t_end) + DRIVER_LATENCY_NS
        record = self.ctx.record_ns(t_end, self.spec.name)
        gain = 3.0 + 2.0 * np.sin((t_trig - self.ctx.t_start_ns) * 1e-9 / 5.0)
        frames = np.arange(self.frame, self.frame + t_trig.size)
        t_mid = self.frames.t_mid_ns[sel]
        for i in range(t_trig.size):
            header = self.msgs.header(int(stamp_ns[i]), f"{self.spec.name}_optical")
            meta = self.msgs.image_meta(header, int(camera_time[i]), int(exp_us[i]), float(gain[i]), 60,
                                        int(status[i]))
            self.ctx.recorder.add(self.meta_topic, record[i], meta)
            if self.encoder is not None and self.render is not None:
                self._pending[int(frames[i])] = (header, int(record[i]) + ENCODE_LATENCY_NS)
                self._emit(self.encoder.encode(self.render(int(t_mid[i]))))
        self.frame += t_trig.size
        self.truth.append({"frame": frames, "t_trigger_ns": t_trig, "t_mid_ns": t_mid,
                           "camera_time_ns": camera_time, "exposure_us": exp_us, "line_status": status,
                           "header_stamp_ns": stamp_ns})

    def _emit(self, packets: list[HevcPacket]) -> None:
        """Record encoded packets with the header and record time of the frame each belongs to (by pts)."""
        for pkt in packets:
            header, record = self._pending.pop(pkt.pts)
            msg = self.msgs.ffmpeg_packet(header, self.spec.width, self.spec.height, FFMPEG_ENCODING, pkt.pts,
                                          pkt.is_keyframe, pkt.data)
            self.ctx.recorder.add(self.video_topic, record, msg)

    def finish(self) -> None:
        """Flush the encoder's delayed packets, if any (never drop a frame)."""
        if self.encoder is not None:
            self._emit(self.encoder.flush())
