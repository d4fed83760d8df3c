"""Write the simulated rig's bundle (`rig/`): rig.yaml, the Ouster metadata JSON, the DBC, camera calibrations.

The PPS protocol (`pps`) is the one the simulated firmware ran (`SimContext.protocol`, all fields written).
Clock-filter parameters are the paper's table (appendix, "Per-sensor Kalman filter noise parameters"); the
Ouster has none (its clock is pulse-locked, see `stages.clock_sync.pulses`). The IMU frame is the body frame
(`body_T_sensor` = identity; the IMU model in `stages.simulate.imu` assumes it).

`simulated_rig` is the same rig.yaml content as the `schemas.rig.Rig` the pipeline loads from it, and
`truth_cameras` the rectified camera of every camera of that rig (what the depth truth is rendered in).
"""

from __future__ import annotations

import shutil
from dataclasses import asdict

import numpy as np
import yaml

from pipeline.camera_geometry import RectifiedCamera, rectified_cameras
from pipeline.config import from_mapping
from pipeline.shards import ShardWriter
from schemas.rig import Rig
from stages.simulate.context import SimContext
from stages.simulate.rig_geometry import BODY_P_GNSS_ANTENNA_M, BODY_T_LIDAR
from stages.simulate.scene import CameraGeometry, Scene, rig_cameras
from stages.simulate.sensors.gnss_can import CAN_TOPIC, DBC_PATH, GPS_TOPIC

FILTERS = {
    "vectornav_syncin": {"r_std_s": 1e-3, "q_diag": [1e-8, 1e-10]},
    "flir_line_status": {"r_std_s": 5e-3, "q_diag": [1e-10, 1e-13]},
    "event_trigger": {"r_std_s": 1e-5, "q_diag": [1e-10, 1e-13]},
}
HOST_FILTER = {"r_std_s": 25e-3, "q_diag": [1e-6, 1e-9]}
RIG_FILE = "rig/rig.yaml"


def _pose(matrix: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(matrix, dtype=np.float64).ravel()]


def _camera(cam: CameraGeometry) -> dict:
    K = cam.K
    return {"width": cam.width, "height": cam.height, "fx": float(K[0, 0]), "fy": float(K[1, 1]),
            "cx": float(K[0, 2]), "cy": float(K[1, 2]), "distortion": [float(v) for v in cam.distortion]}


def rig_yaml(ctx: SimContext, cameras: dict[str, CameraGeometry]) -> dict:
    """The rig.yaml content of this simulation (see `schemas.rig`)."""
    preset = ctx.preset
    sensors: dict[str, dict] = {
        "imu": {"kind": "vectornav_imu", "topic": "/vectornav/imu", "msgtype": "sensor_msgs/msg/Imu", "role": "imu",
                "extra_topics": {"time": "/vectornav/raw/time"}, "body_T_sensor": _pose(np.eye(4)),
                "sync": {"kind": "vectornav_syncin", "line": "IMU", "clock_filter": FILTERS["vectornav_syncin"]}},
        "lidar": {"kind": "ouster_lidar", "topic": "/lidar_packets", "msgtype": "ouster_sensor_msgs/msg/PacketMsg",
                  "role": "lidar", "extra_topics": {"time_status": "/ouster_time_status"},
                  "metadata": "ouster_metadata.json", "body_T_sensor": _pose(BODY_T_LIDAR),
                  "sync": {"kind": "ouster_sync_pulse_in", "line": "LIDAR"}},
        "gps": {"kind": "gnss", "topic": GPS_TOPIC, "msgtype": "sensor_msgs/msg/NavSatFix", "role": "gnss",
                "body_T_sensor": _pose(np.block([[np.eye(3), BODY_P_GNSS_ANTENNA_M[:, None]], [np.zeros((1, 3)), 1]])),
                "sync": {"kind": "host"}},
        "can": {"kind": "can", "topic": CAN_TOPIC, "msgtype": "can_msgs/msg/Frame", "role": "vehicle",
                "dbc": DBC_PATH.name, "body_T_sensor": _pose(np.eye(4)), "sync": {"kind": "host"}},
    }
    for spec in preset.rgb_cameras:
        sensors[spec.name] = {
            "kind": "flir_camera", "topic": f"/cam_sync/{spec.name}/image_raw/ffmpeg",
            "msgtype": "ffmpeg_image_transport_msgs/msg/FFMPEGPacket", "role": spec.role,
            "extra_topics": {"meta": f"/cam_sync/{spec.name}/meta"}, "camera": _camera(cameras[spec.name]),
            "body_T_sensor": _pose(cameras[spec.name].body_T_cam),
            "sync": {"kind": "flir_line_status", "line": "RGB_1HZ", "clock_filter": FILTERS["flir_line_status"]},
        }
    for spec in preset.event_cameras:
        sensors[spec.name] = {
            "kind": "event_camera", "topic": f"/{spec.name}/events", "msgtype": "event_camera_msgs/msg/EventPacket",
            "role": spec.role, "camera": _camera(cameras[spec.name]),
            "body_T_sensor": _pose(cameras[spec.name].body_T_cam),
            "sync": {"kind": "event_trigger", "line": "EVENT", "clock_filter": FILTERS["event_trigger"]},
        }
    return {"name": f"octosense-sim-{preset.name}", "sensors": sensors, "pps": asdict(ctx.protocol),
            "host_clock_filter": HOST_FILTER}


def simulated_rig(ctx: SimContext, cameras: dict[str, CameraGeometry]) -> Rig:
    """The `Rig` that `rig/rig.yaml` of this simulation loads into (built from the same content, not re-read)."""
    return from_mapping(Rig, rig_yaml(ctx, cameras), RIG_FILE)


def truth_cameras(ctx: SimContext, cameras: dict[str, CameraGeometry]) -> dict[str, RectifiedCamera]:
    """The rectified camera (mode auto) of every RGB (`flir_camera`) and event camera of the preset, by name:
    Bouguet stereo for a left/right pair of a kind, else the undistorted camera (R = I)."""
    rig = simulated_rig(ctx, cameras)
    out: dict[str, RectifiedCamera] = {}
    for kind, specs in (("flir_camera", ctx.preset.rgb_cameras), ("event_camera", ctx.preset.event_cameras)):
        if specs:
            out.update(rectified_cameras(rig, RIG_FILE, kind, [c.name for c in specs], "auto",
                                         needed_for="simulate renders depth/flow truth in it"))
    return out


def write_rig_bundle(shards: ShardWriter, ctx: SimContext, ouster_metadata_json: str, scene: Scene | None) -> None:
    """Write `rig/` into the simulation output."""
    cameras = scene.cameras if scene is not None else rig_cameras(ctx.preset)
    shards.add_file("rig", "rig.yaml").write_text(yaml.safe_dump(rig_yaml(ctx, cameras), sort_keys=True))
    shards.add_file("rig", "ouster_metadata.json").write_text(ouster_metadata_json)
    shutil.copyfile(DBC_PATH, shards.add_file("rig", DBC_PATH.name))
