"""Depth/flow truth at the LiDAR's sample times, in every camera's rectified camera: `truth/<camera>/depth_flow/`.

The frames are the run's `SimContext.depth_truth_frames`: for each LiDAR scan, the left RGB camera's frame whose
mid-exposure `t_mid_ns` is nearest the scan's last column (`stages.simulate.schedule`). At such a frame's time t
every RGB and event camera of the preset gets `frame_NNNNNN.npz` (NNNNNN = the left RGB frame index, so all
cameras share keys), rendered in its rectified camera (`rig_bundle.truth_cameras`: mode auto on the simulated
rig, Bouguet for a left/right pair of a kind, else the undistorted camera) at pose world_T_body(t) @ body_T_rect:

- `depth_m` (H,W) float32 z-depth (inf = no hit); `dynamic_mask` (H,W) bool (a moving vehicle);
- `flow_px` (H,W,2) float32 forward flow to `t_next_ns` (the next left RGB frame's `t_mid_ns`) into the same
  rectified camera at that time (NaN where the point is behind it);
- `world_T_rect` (4,4) float64, `K` (3,3) float64 (px), `rect_R_cam` (3,3) float64, `t_ns`, `t_next_ns`,
  `frame` int64.

The schedule is decided for the whole recording up front, so a frame triggered in one time chunk is labelled the
same whichever chunk its scan end falls in; frames are written in the chunk of their trigger.
"""

from __future__ import annotations

import numpy as np

from pipeline.camera_geometry import RectifiedCamera
from stages.simulate.api import depth_flow_stream, frame_shard_name
from stages.simulate.context import SimContext
from stages.simulate.rig_bundle import truth_cameras
from stages.simulate.scene import Scene


class DepthTruthWriter:
    """Writes the depth/flow truth of every camera at the left RGB camera's depth-truth frames."""

    def __init__(self, ctx: SimContext, scene: Scene) -> None:
        self.ctx, self.scene = ctx, scene
        self.cameras: dict[str, RectifiedCamera] = truth_cameras(ctx, scene.cameras)
        self.left = ctx.camera_frames(ctx.preset.left_rgb_camera.name)
        self.frames = ctx.depth_truth_frames
        self.next = 0

    def publish(self, t0_ns: int, t1_ns: int) -> None:
        """Truth of the depth-truth frames triggered before `t1_ns` (and not yet written)."""
        trig = self.left.trigger_ns
        while self.next < self.frames.size and trig[self.frames[self.next]] < t1_ns:
            self._write(int(self.frames[self.next]))
            self.next += 1

    def _write(self, frame: int) -> None:
        t = int(self.left.t_mid_ns[frame])
        t_next = self.left.next_t_mid_ns(frame)
        for name, cam in self.cameras.items():
            truth = self.scene.rectified_truth(cam, t, t_next)
            self.ctx.truth.write_npz(depth_flow_stream(name), frame_shard_name(frame), compressed=True,
                                     depth_m=truth.depth_m, flow_px=truth.flow_px, dynamic_mask=truth.dynamic_mask,
                                     world_T_rect=self.scene.world_T_rect(cam, t), K=cam.K,
                                     rect_R_cam=cam.rect_R_cam, t_ns=np.int64(t), t_next_ns=np.int64(t_next),
                                     frame=np.int64(frame))

    def finish(self) -> None:
        """Record each camera's rectified camera (mode, size, K, rect_R_cam) in its stream's manifest info."""
        for name, cam in self.cameras.items():
            if self.next:
                self.ctx.truth.set_info(depth_flow_stream(name), frames=int(self.next), **cam.info())
