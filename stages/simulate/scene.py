"""The rendered side of a simulation: the procedural world and every camera's model and mounting.

Cameras are global-shutter pinhole models with plumb_bob distortion (`rig_geometry.DEFAULT_PLUMB_BOB`) at
`rig_geometry`'s stereo mountings (role `left` or `right`). Truth depth/flow is rendered in a camera's rectified
camera (`pipeline.camera_geometry.RectifiedCamera`: K_rect, no distortion, the rectifying rotation), at the
pose `world_T_body(t) @ body_T_rect`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline.camera_geometry import RectifiedCamera
from stages.simulate import rig_geometry as geo
from stages.simulate.camera import RectifiedTruth, render_camera, render_rectified_truth
from stages.simulate.context import SimContext
from stages.simulate.presets import CameraSpec, Preset
from stages.simulate.trajectory import Trajectory
from stages.simulate.world import World

_MOUNTS = {
    ("rgb", "left"): geo.BODY_T_RGB_LEFT,
    ("rgb", "right"): geo.BODY_T_RGB_RIGHT,
    ("event", "left"): geo.BODY_T_EVENT_LEFT,
    ("event", "right"): geo.BODY_T_EVENT_RIGHT,
}


@dataclass(frozen=True)
class CameraGeometry:
    """Intrinsics K (3,3), distortion (5,), size (px) and mounting body_T_cam (4,4) of one camera."""

    K: np.ndarray
    distortion: np.ndarray
    width: int
    height: int
    body_T_cam: np.ndarray


def camera_geometry(spec: CameraSpec, kind: str) -> CameraGeometry:
    """The model of camera `spec` (`kind` is "rgb" or "event")."""
    return CameraGeometry(geo.pinhole_K(spec.width, spec.height, spec.hfov_deg), geo.DEFAULT_PLUMB_BOB.copy(),
                          spec.width, spec.height, _MOUNTS[(kind, spec.role)])


def rig_cameras(preset: Preset) -> dict[str, CameraGeometry]:
    """Every camera of the preset by name."""
    cams = {c.name: camera_geometry(c, "rgb") for c in preset.rgb_cameras}
    cams.update({c.name: camera_geometry(c, "event") for c in preset.event_cameras})
    return cams


@dataclass
class Scene:
    """World + cameras, with renderers bound to the true trajectory."""

    world: World
    trajectory: Trajectory
    cameras: dict[str, CameraGeometry]

    @classmethod
    def build(cls, ctx: SimContext) -> Scene:
        """The world for this run's seed along its trajectory."""
        world = World.build(ctx.seed, ctx.trajectory)
        return cls(world, ctx.trajectory, rig_cameras(ctx.preset))

    def world_T_cam(self, name: str, t_ns: int) -> np.ndarray:
        """(4,4) pose of camera `name` at main time `t_ns`."""
        return self.trajectory.world_T_body(np.array([t_ns]))[0] @ self.cameras[name].body_T_cam

    def camera_renderer(self, spec: CameraSpec) -> Callable[[int], np.ndarray]:
        """`render(t_ns) -> (H, W) float32 intensity in [0, 1]` of camera `spec` (distorted image)."""
        cam = self.cameras[spec.name]

        def render(t_ns: int) -> np.ndarray:
            return render_camera(self.world, cam.K, cam.distortion, cam.width, cam.height,
                                 self.world_T_cam(spec.name, t_ns), t_ns).intensity

        return render

    def world_T_rect(self, cam: RectifiedCamera, t_ns: int) -> np.ndarray:
        """(4,4) pose of rectified camera `cam` at main time `t_ns`."""
        return self.trajectory.world_T_body(np.array([t_ns]))[0] @ cam.body_T_rect

    def rectified_truth(self, cam: RectifiedCamera, t_ns: int, t_next_ns: int) -> RectifiedTruth:
        """Depth, forward flow to `t_next_ns` (into the same rectified camera then) and dynamic mask at `t_ns` in
        rectified camera `cam`."""
        return render_rectified_truth(self.world, cam.K, cam.width, cam.height, self.world_T_rect(cam, t_ns),
                                      t_ns, self.world_T_rect(cam, t_next_ns), t_next_ns)
