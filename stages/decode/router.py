"""Which topic goes to which output stream, and how it is decoded.

A topic's message type picks its kind (`KIND_BY_MSGTYPE`); types not listed there are unknown: listed in the
manifest and skipped, never deserialised. Stream names:

- with a rig bundle, a sensor's topic and its `extra_topics` go to the stream named after the sensor; the
  sensor's main topic writes the kind's default table (`DEFAULT_TABLE`), an extra topic the table named by its
  key (`extra_topics: {time_status: /ouster_time_status}` -> `lidar/time_status/`). Bag topics the rig does
  not name are decoded as without a rig;
- without one, a topic's stream is its name with the leading "/" dropped and "/" replaced by "."
  (`/event_camera/events` -> `event_camera.events`); the Ouster packet topics of one namespace share the
  stream named after its lidar topic (`/ouster/lidar_packets` and `/ouster/imu_packets` -> `ouster.lidar_packets`).

Camera metadata (ImageMetaData) is joined into a video stream's frame table: with a rig, the camera sensor's
extra topic of that type; without, the ImageMetaData topic whose namespace contains the video topic
(`/cam_sync/cam0/meta` for `/cam_sync/cam0/image_raw/ffmpeg`).
"""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.rig_bundle import RigBundle
from schemas.rig import SensorSpec

KIND_BY_MSGTYPE = {
    "event_camera_msgs/msg/EventPacket": "events",
    "ouster_sensor_msgs/msg/PacketMsg": "lidar_packets",  # ouster-ros 0.10+ (ROS 2)
    "ouster_ros/msg/PacketMsg": "lidar_packets",  # ouster-ros (ROS 1, and ROS 2 before 0.10): the same `uint8[] buf`
    "ffmpeg_image_transport_msgs/msg/FFMPEGPacket": "video",
    "flir_camera_msgs/msg/ImageMetaData": "image_meta",
    "sensor_msgs/msg/Imu": "imu",
    "vectornav_msgs/msg/TimeGroup": "timegroup",
    "sensor_msgs/msg/NavSatFix": "navsatfix",
    "nav_msgs/msg/Odometry": "odometry",
    "ouster_http_node/msg/TimeStatus": "ouster_time_status",
    "can_msgs/msg/Frame": "can",
}
DEFAULT_TABLE = {
    "imu": "imu",
    "timegroup": "time",
    "navsatfix": "fix",
    "odometry": "odometry",
    "ouster_time_status": "time_status",
    "image_meta": "meta",
    "events": "cd",
    "lidar_packets": "scans",
    "video": "frames",
    "can": "frames",
}
STREAM_TYPE = {  # manifest `type` of a stream decoded without a rig sensor
    "events": "event_camera",
    "lidar_packets": "ouster_lidar",
    "video": "video",
    "image_meta": "camera_meta",
    "imu": "imu",
    "timegroup": "vectornav_timegroup",
    "navsatfix": "gnss",
    "odometry": "odometry",
    "ouster_time_status": "ouster_time_status",
    "can": "can",
}


def topic_stream_name(topic: str) -> str:
    """Stream name of a topic without a rig: `/a/b/c` -> `a.b.c`."""
    return topic.lstrip("/").replace("/", ".")


def _namespace(topic: str) -> str:
    return topic.rsplit("/", 1)[0]


@dataclass(frozen=True)
class Route:
    """Where one topic goes: its stream, the table it writes there, and the rig sensor behind it (if any)."""

    topic: str
    msgtype: str
    kind: str
    stream: str
    table: str
    sensor: str | None = None
    spec: SensorSpec | None = None

    @property
    def stream_type(self) -> str:
        """The manifest `type` of the stream: the rig sensor's kind, else the message kind's."""
        return self.spec.kind if self.spec is not None else STREAM_TYPE[self.kind]


class TopicRouter:
    """Routes topics to streams (see the module docstring); `route` is called once per topic."""

    def __init__(self, rig: RigBundle | None) -> None:
        self.rig = rig
        self._rig_topics: dict[str, tuple[str, SensorSpec, str | None]] = {}  # topic -> (sensor, spec, extra key)
        if rig is not None:
            for name, spec in rig.rig.sensors.items():
                self._rig_topics[spec.topic] = (name, spec, None)
                for key, topic in spec.extra_topics.items():
                    self._rig_topics[topic] = (name, spec, key)
        self._used = {name for name, _, _ in self._rig_topics.values()}
        self._by_topic: dict[str, Route] = {}
        self._lidar_by_namespace: dict[str, str] = {}  # namespace -> stream of its Ouster packet topics (no rig)

    @property
    def rig_topics(self) -> dict[str, str]:
        """Topic -> sensor name of every topic the rig names."""
        return {topic: name for topic, (name, _, _) in self._rig_topics.items()}

    def route(self, topic: str, msgtype: str) -> Route | None:
        """The route of `topic` carrying `msgtype`, or None when the type is unknown."""
        if topic in self._by_topic:
            return self._by_topic[topic]
        kind = KIND_BY_MSGTYPE.get(msgtype)
        if kind is None:
            return None
        if topic in self._rig_topics:
            sensor, spec, key = self._rig_topics[topic]
            table = DEFAULT_TABLE[kind] if key is None else key
            route = Route(topic, msgtype, kind, sensor, table, sensor, spec)
        elif kind == "lidar_packets" and _namespace(topic) in self._lidar_by_namespace:
            # the lidar and IMU packet topics of one Ouster driver (`<ns>/lidar_packets`, `<ns>/imu_packets`) are
            # one sensor: one stream, one decoder
            route = Route(topic, msgtype, kind, self._lidar_by_namespace[_namespace(topic)], DEFAULT_TABLE[kind])
        else:
            name = topic
            if kind == "lidar_packets" and topic.rsplit("/", 1)[-1] == "imu_packets":
                name = _namespace(topic) + "/lidar_packets"
            stream = topic_stream_name(name)
            while stream in self._used:
                stream += "_"
            self._used.add(stream)
            if kind == "lidar_packets":
                self._lidar_by_namespace[_namespace(topic)] = stream
            route = Route(topic, msgtype, kind, stream, DEFAULT_TABLE[kind])
        self._by_topic[topic] = route
        return route

    def meta_partner(self, video: Route, topics: dict[str, str]) -> str | None:
        """The ImageMetaData topic to join into `video`'s frame table, among `topics` (topic -> msgtype)."""
        metas = [t for t, m in topics.items() if KIND_BY_MSGTYPE.get(m) == "image_meta"]
        if video.spec is not None:
            same = [t for t in metas if t in video.spec.extra_topics.values()]
            if same:
                return same[0]
        inside = [t for t in metas if _namespace(t) and video.topic.startswith(_namespace(t) + "/")]
        return max(inside, key=len) if inside else None
