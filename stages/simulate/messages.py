"""Builders of the ROS message objects the simulator records (rosbags typestore classes)."""

from __future__ import annotations

from typing import Any

import numpy as np
from rosbags.typesys.store import Typestore

from schemas.units import NS_PER_S


class MessageFactory:
    """Message constructors bound to one typestore (standard ROS 2 types + the rig's custom types)."""

    def __init__(self, store: Typestore) -> None:
        self.t = store.types

    def time(self, ns: int) -> Any:
        """builtin_interfaces/Time of int64 ns."""
        sec, nanosec = divmod(int(ns), NS_PER_S)
        return self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)

    def header(self, ns: int, frame_id: str) -> Any:
        """std_msgs/Header stamped `ns`."""
        return self.t["std_msgs/msg/Header"](stamp=self.time(ns), frame_id=frame_id)

    def imu(self, header: Any, gyro_radps: np.ndarray, accel_mps2: np.ndarray) -> Any:
        """sensor_msgs/Imu without orientation (orientation_covariance[0] = -1 marks it absent)."""
        v3 = self.t["geometry_msgs/msg/Vector3"]
        quat = self.t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0
        return self.t["sensor_msgs/msg/Imu"](
            header=header,
            orientation=quat,
            orientation_covariance=no_orientation,
            angular_velocity=v3(x=float(gyro_radps[0]), y=float(gyro_radps[1]), z=float(gyro_radps[2])),
            angular_velocity_covariance=np.diag([3.7e-6] * 3).ravel(),
            linear_acceleration=v3(x=float(accel_mps2[0]), y=float(accel_mps2[1]), z=float(accel_mps2[2])),
            linear_acceleration_covariance=np.diag([7.8e-4] * 3).ravel(),
        )

    def timegroup(self, header: Any, group_fields: int, timestartup_ns: int, timesyncin_ns: int,
                  syncincnt: int) -> Any:
        """vectornav_msgs/TimeGroup with the fields the VN-100 fills in our configuration."""
        t = self.t
        return t["vectornav_msgs/msg/TimeGroup"](
            header=header, group_fields=group_fields, timestartup=timestartup_ns, timegps=0, gpstow=0, gpsweek=0,
            timesyncin=timesyncin_ns, timegpspps=0,
            timeutc=t["vectornav_msgs/msg/TimeUTC"](year=0, month=0, day=0, hour=0, min=0, sec=0, ms=0),
            syncincnt=syncincnt, syncoutcnt=0,
            timestatus=t["vectornav_msgs/msg/TimeStatus"](time_ok=0, date_ok=0, utctime_ok=0),
        )

    def navsatfix(self, header: Any, lla: np.ndarray, covariance_diag_m2: np.ndarray, status: int) -> Any:
        """sensor_msgs/NavSatFix (GPS service) with a diagonal known covariance."""
        t = self.t
        return t["sensor_msgs/msg/NavSatFix"](
            header=header,
            status=t["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
            latitude=float(lla[0]), longitude=float(lla[1]), altitude=float(lla[2]),
            position_covariance=np.diag(covariance_diag_m2).ravel().astype(np.float64),
            position_covariance_type=2,
        )

    def can_frame(self, header: Any, frame_id: int, data: bytes) -> Any:
        """can_msgs/Frame, standard id, data padded to 8 bytes."""
        payload = np.zeros(8, dtype=np.uint8)
        payload[: len(data)] = np.frombuffer(data, dtype=np.uint8)
        return self.t["can_msgs/msg/Frame"](
            header=header, id=frame_id, is_rtr=False, is_extended=False, is_error=False, dlc=len(data), data=payload
        )

    def time_status(self, poll_ns: int, timestamp_time_ns: int, locked: bool, diagnostics: int) -> Any:
        """ouster_http_node/TimeStatus (no header; `stamp` is the host time of the poll)."""
        return self.t["ouster_http_node/msg/TimeStatus"](
            stamp=self.time(poll_ns), timestamp_time=timestamp_time_ns, sync_pulse_locked=locked,
            diagnostics_count=diagnostics, diagnostics_count_unfiltered=diagnostics, time_options_sync_pulse_in=1,
        )

    def packet(self, buf: np.ndarray | bytes) -> Any:
        """ouster_sensor_msgs/PacketMsg."""
        return self.t["ouster_sensor_msgs/msg/PacketMsg"](buf=np.frombuffer(bytes(buf), dtype=np.uint8))

    def event_packet(self, header: Any, width: int, height: int, seq: int, words: np.ndarray) -> Any:
        """event_camera_msgs/EventPacket of EVT3 words (little-endian uint16)."""
        return self.t["event_camera_msgs/msg/EventPacket"](
            header=header, height=height, width=width, seq=seq, time_base=0, encoding="evt3", is_bigendian=False,
            events=np.asarray(words, dtype="<u2").view(np.uint8),
        )

    def image_meta(self, header: Any, camera_time_ns: int, exposure_us: int, gain_db: float, brightness: int,
                   line_status: int) -> Any:
        """flir_camera_msgs/ImageMetaData (fork with line_status)."""
        return self.t["flir_camera_msgs/msg/ImageMetaData"](
            header=header, camera_time=camera_time_ns, brightness=brightness, exposure_time=exposure_us,
            max_exposure_time=8000, line_status=line_status, gain=float(gain_db),
        )

    def ffmpeg_packet(self, header: Any, width: int, height: int, encoding: str, pts: int, keyframe: bool,
                      data: bytes) -> Any:
        """ffmpeg_image_transport_msgs/FFMPEGPacket."""
        return self.t["ffmpeg_image_transport_msgs/msg/FFMPEGPacket"](
            header=header, width=width, height=height, encoding=encoding, pts=pts, flags=int(keyframe),
            is_bigendian=False, data=np.frombuffer(data, dtype=np.uint8),
        )
