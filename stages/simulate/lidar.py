"""Ouster OS1 model: real-format metadata JSON, per-column (rolling) ray casting, LidarFrame and UDP packets.

Geometry uses ouster-sdk's own XYZLut (use_extrinsics=False): a return of range r (m) in pixel (u, v) of the
staggered frame decodes to offset[u, v] + r * unit_dir[u, v] in the Ouster *sensor* frame, so each ray is
cast from offset along unit_dir with the sensor pose at that column's own time, and decoding the packets with
the SDK gives the true hit points up to the range noise of the sensor model.

Returns follow `presets.LidarNoise` (the OS1 datasheet's range precision, range limit, a grazing-incidence cutoff
and random drop-out): the packets hold the noisy range in mm (RNG19: 1..2^19-1 mm, 0 = no return); the truth
keeps the exact range, the reported one and, per pixel, why there is no return (`RETURN_*` codes).
"""

from __future__ import annotations

import json
import logging
import zlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from stages.simulate.kernels import dot_rows
from stages.simulate.mesh import CLASS_ID
from stages.simulate.presets import EXACT_LIDAR, LidarNoise
from stages.simulate.schedule import scan_column_times_ns
from stages.simulate.world import SUN_DIR_WORLD, World

if TYPE_CHECKING:
    from ouster.sdk import core

    from stages.simulate.trajectory import Trajectory

log = logging.getLogger(__name__)

UDP_PROFILE = "RNG19_RFL8_SIG16_NIR16"
OS1_LIDAR_ORIGIN_TO_BEAM_ORIGIN_MM = 15.806
OS1_LIDAR_TO_SENSOR = [-1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 36.18, 0.0, 0.0, 0.0, 1.0]
OS1_IMU_TO_SENSOR = [1.0, 0.0, 0.0, 6.253, 0.0, 1.0, 0.0, -11.775, 0.0, 0.0, 1.0, 7.645, 0.0, 0.0, 0.0, 1.0]
OS1_AZIMUTH_PATTERN_DEG = (3.164, 1.055, -1.055, -3.164)
VERTICAL_FOV_DEG = 45.0
RNG19_MAX_MM = (1 << 19) - 1
STATUS_VALID = 0x1
# Why a pixel holds (or lacks) a return: truth `return_status` (H,W) uint8.
RETURN_OK = 0
RETURN_NO_SURFACE = 1  # the beam hits nothing
RETURN_OUT_OF_RANGE = 2  # true or noisy range outside [min_range_m, max_range_m]
RETURN_GRAZING = 3  # incidence angle beyond the grazing cutoff
RETURN_DROPOUT = 4  # random drop-out
_MODES = {(512, 10), (1024, 10), (2048, 10), (512, 20), (1024, 20)}


def ouster_metadata_json(rows: int = 64, cols: int = 1024, rate_hz: int = 10, serial: str = "122233000123",
                         init_id: int = 7_340_032, udp_dest: str = "192.168.1.10") -> str:
    """Complete fw-2.5-style nested metadata JSON of an OS1-`rows` in lidar_mode `cols`x`rate_hz` with the
    RNG19_RFL8_SIG16_NIR16 profile and TIME_FROM_SYNC_PULSE_IN timestamps; validated with ouster-sdk.

    Beam altitudes span +-22.5 deg with a small per-unit calibration ripple seeded by the serial number."""
    from ouster.sdk import core

    if (cols, rate_hz) not in _MODES:
        raise ValueError(f"ouster_metadata_json lidar mode {cols}x{rate_hz} is not an Ouster mode; "
                         f"use one of {sorted(_MODES)}")
    if rows not in (32, 64, 128):
        raise ValueError(f"ouster_metadata_json rows={rows}; an OS1 has 32, 64 or 128 beams")
    if not serial.isdigit():
        raise ValueError(f"ouster_metadata_json serial={serial!r} must be decimal digits (prod_sn)")
    if not 0 < init_id < (1 << 24):
        raise ValueError(f"ouster_metadata_json init_id={init_id} must fit the 24-bit packet field "
                         "(1..16777215)")
    ripple = np.random.default_rng(zlib.crc32(serial.encode())).uniform(-0.03, 0.03, rows)
    altitude = np.round(np.linspace(VERTICAL_FOV_DEG / 2, -VERTICAL_FOV_DEG / 2, rows) + ripple, 3)
    azimuth = np.array([OS1_AZIMUTH_PATTERN_DEG[i % 4] for i in range(rows)])
    # destagger shift of each row: its azimuth offset in columns, relative to the smallest offset.
    shift = np.round((azimuth - azimuth.min()) / 360.0 * cols).astype(int)
    mode = f"{cols}x{rate_hz}"
    beam_to_lidar = [1.0, 0.0, 0.0, OS1_LIDAR_ORIGIN_TO_BEAM_ORIGIN_MM, 0.0, 1.0, 0.0, 0.0,
                     0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]
    meta = {
        "sensor_info": {
            "build_date": "2023-09-29T19:30:47Z", "build_rev": "v2.5.3",
            "image_rev": "ousteros-image-prod-aries-v2.5.3+20230929193047", "initialization_id": int(init_id),
            "prod_line": f"OS-1-{rows}", "prod_pn": "840-102145-D", "prod_sn": serial, "status": "RUNNING",
        },
        "beam_intrinsics": {
            "beam_altitude_angles": altitude.tolist(), "beam_azimuth_angles": azimuth.tolist(),
            "beam_to_lidar_transform": beam_to_lidar,
            "lidar_origin_to_beam_origin_mm": OS1_LIDAR_ORIGIN_TO_BEAM_ORIGIN_MM,
        },
        "lidar_intrinsics": {"lidar_to_sensor_transform": OS1_LIDAR_TO_SENSOR},
        "imu_intrinsics": {"imu_to_sensor_transform": OS1_IMU_TO_SENSOR},
        "lidar_data_format": {
            "column_window": [0, cols - 1], "columns_per_frame": cols, "columns_per_packet": 16,
            "fps": rate_hz,
            "pixel_shift_by_row": shift.tolist(), "pixels_per_column": rows, "udp_profile_imu": "LEGACY",
            "udp_profile_lidar": UDP_PROFILE,
        },
        "config_params": {
            "azimuth_window": [0, 360000], "columns_per_packet": 16, "lidar_mode": mode,
            "multipurpose_io_mode": "OFF", "nmea_baud_rate": "BAUD_9600", "nmea_ignore_valid_char": 0,
            "nmea_in_polarity": "ACTIVE_HIGH", "nmea_leap_seconds": 0, "operating_mode": "NORMAL",
            "phase_lock_enable": False, "phase_lock_offset": 0, "signal_multiplier": 1,
            "sync_pulse_in_polarity": "ACTIVE_HIGH", "sync_pulse_out_angle": 360,
            "sync_pulse_out_frequency": 1,
            "sync_pulse_out_polarity": "ACTIVE_HIGH", "sync_pulse_out_pulse_width": 10,
            "timestamp_mode": "TIME_FROM_SYNC_PULSE_IN", "udp_dest": udp_dest, "udp_port_imu": 7503,
            "udp_port_lidar": 7502, "udp_profile_imu": "LEGACY", "udp_profile_lidar": UDP_PROFILE,
        },
        "calibration_status": {"reflectivity": {"valid": True, "timestamp": "2023-09-29T19:30:47"}},
    }
    text = json.dumps(meta, indent=4)
    info, issues = core.parse_and_validate_metadata(text)
    problems = [str(i) for i in list(issues.critical) + list(issues.warning)]
    if info is None or problems or str(info.format.udp_profile_lidar) != UDP_PROFILE:
        profile = None if info is None else info.format.udp_profile_lidar
        raise RuntimeError(f"generated Ouster metadata did not validate (profile {profile}): {problems}")
    return text


def column_times_ns(frame_start_ns: int, info: core.SensorInfo) -> np.ndarray:
    """(W,) int64 firing time of each column of a frame that starts at frame_start_ns (evenly spaced)."""
    return scan_column_times_ns(frame_start_ns, info.format.columns_per_frame, info.format.fps)


@dataclass(frozen=True)
class LidarRays:
    """XYZLut geometry (staggered, sensor frame): unit_dir (H,W,3) and offset_m (H,W,3) float64."""

    unit_dir: np.ndarray
    offset_m: np.ndarray

    @classmethod
    def from_info(cls, info: core.SensorInfo) -> LidarRays:
        from ouster.sdk import core

        lut = core.XYZLut(info, use_extrinsics=False)
        h, w = info.format.pixels_per_column, info.format.columns_per_frame
        direction = np.asarray(lut.direction, np.float64).reshape(h, w, 3)
        norm = np.linalg.norm(direction, axis=-1, keepdims=True)
        return cls(unit_dir=direction / norm, offset_m=np.asarray(lut.offset, np.float64).reshape(h, w, 3))


@dataclass(frozen=True)
class ScanTruth:
    """Truth for one scan, staggered like the frame's fields.

    range_m (H,W) float64 true range along each beam (inf: no surface; may exceed the max range reported);
    point_world (H,W,3) float64 hit points (NaN no hit); is_dynamic (H,W) bool; object_id (H,W) int32;
    class_id (H,W) int8; world_T_lidar (W,4,4) per-column sensor pose; column_t_ns (W,) int64 main clock;
    range_mm (H,W) uint32 the range the packets hold (noisy, 0 = no return); return_status (H,W) uint8 (RETURN_*);
    cos_incidence (H,W) float64 |cos| of the angle between beam and surface normal (0 where no surface)."""

    range_m: np.ndarray
    point_world: np.ndarray
    is_dynamic: np.ndarray
    object_id: np.ndarray
    class_id: np.ndarray
    world_T_lidar: np.ndarray
    column_t_ns: np.ndarray
    range_mm: np.ndarray
    return_status: np.ndarray
    cos_incidence: np.ndarray


def measure_ranges(true_range_m: np.ndarray, cos_incidence: np.ndarray, noise: LidarNoise,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The sensor's reading of exact ranges (any shape): (range_mm uint32, 0 = no return; return_status uint8).

    Gaussian noise of `noise.range_std_m(true range)`, rounded to whole mm (the RNG19 unit) and kept within the
    field (1..2^19-1 mm); no return for no surface, a true or noisy range outside the range limits, incidence
    beyond the grazing cutoff, or a random drop-out (`noise.dropout_rate`). Draws the same random numbers
    whatever the scene (one normal and one uniform per pixel), so a seed gives the same stream."""
    true_range = np.asarray(true_range_m, dtype=np.float64)
    gauss = rng.standard_normal(true_range.shape)
    drop = rng.random(true_range.shape) < noise.dropout_rate
    finite = np.isfinite(true_range)
    safe = np.where(finite, true_range, 0.0)
    measured = safe + gauss * noise.range_std_m(safe)
    in_range = ((safe >= noise.min_range_m) & (safe <= noise.max_range_m)
                & (measured >= noise.min_range_m) & (measured <= noise.max_range_m))
    grazing = np.asarray(cos_incidence, dtype=np.float64) < np.cos(np.deg2rad(noise.grazing_cutoff_deg)) - 1e-12
    status = np.full(true_range.shape, RETURN_OK, dtype=np.uint8)
    status[drop] = RETURN_DROPOUT
    status[grazing] = RETURN_GRAZING
    status[~in_range] = RETURN_OUT_OF_RANGE
    status[~finite] = RETURN_NO_SURFACE
    returned = status == RETURN_OK
    range_mm = np.clip(np.rint(np.where(returned, measured, 0.0) * 1000.0), 1, RNG19_MAX_MM)
    return np.where(returned, range_mm, 0).astype(np.uint32), status


def render_scan(world: World, info: core.SensorInfo, body_T_lidar: np.ndarray, trajectory: Trajectory,
                column_t_ns: np.ndarray, column_t_dev_ns: np.ndarray, frame_id: int, rng: np.random.Generator,
                rays: LidarRays | None = None,
                noise: LidarNoise = EXACT_LIDAR) -> tuple[core.LidarFrame, ScanTruth]:
    """Render one rolling-shutter scan: column v is cast with the sensor pose at column_t_ns[v] (main clock)
    and stamped column_t_dev_ns[v] (device clock ns). body_T_lidar is the Ouster sensor frame on the car.

    Returns the LidarFrame (RANGE mm, REFLECTIVITY, SIGNAL, NEAR_IR, timestamps, measurement ids, status) and
    its ScanTruth. `rays` caches LidarRays.from_info(info); `noise` is the sensor's measurement model
    (`measure_ranges`; the default `EXACT_LIDAR` reports the exact range to the mm, the publisher passes the
    preset's `OS1_NOISE`)."""
    from ouster.sdk import core

    h, w = info.format.pixels_per_column, info.format.columns_per_frame
    column_t_ns = np.asarray(column_t_ns, np.int64)
    column_t_dev_ns = np.asarray(column_t_dev_ns, np.int64)
    for name, arr in (("column_t_ns", column_t_ns), ("column_t_dev_ns", column_t_dev_ns)):
        if arr.shape != (w,):
            raise ValueError(f"render_scan {name} has shape {arr.shape}; the metadata needs ({w},) "
                             "column times")
    if (column_t_dev_ns < 0).any():
        raise ValueError("render_scan column_t_dev_ns has negative times; the Ouster timestamp field is "
                         "uint64 (offset the device clock)")
    rays = LidarRays.from_info(info) if rays is None else rays
    world_T_lidar = trajectory.world_T_body(column_t_ns) @ np.asarray(body_T_lidar, np.float64)
    origins, dirs = _sweep_rays(world_T_lidar, rays.offset_m, rays.unit_dir)
    ray_t = np.broadcast_to(column_t_ns, (h, w)).ravel()
    hits = world.cast(origins.reshape(-1, 3), dirs.reshape(-1, 3), ray_t)

    true_range = hits.range_m.reshape(h, w)
    cos_inc = np.abs(np.einsum("hwi,hwi->hw", hits.normal_world.reshape(h, w, 3).astype(np.float64), dirs))
    range_mm, status = measure_ranges(true_range, cos_inc, noise, rng)
    returned = range_mm > 0
    measured = range_mm.astype(np.float64) / 1000.0

    albedo = hits.albedo.reshape(h, w).astype(np.float64)
    retro = hits.class_id.reshape(h, w) == CLASS_ID["lane_marking"]
    refl = np.where(retro, np.clip(np.round(230.0 * albedo), 101, 255),
                    np.clip(np.round(100.0 * albedo), 1, 100))
    r_safe = np.maximum(np.where(returned, measured, 1.0), 1.0)
    signal = albedo * (1.0 + 2.0 * retro) * np.maximum(cos_inc, 0.05) * 3.0e5 / r_safe**2 + 8.0
    signal = signal + rng.normal(0.0, 1.0, (h, w)) * np.sqrt(signal)
    lit = np.clip(dot_rows(hits.normal_world.astype(np.float64), SUN_DIR_WORLD), 0.0, None).reshape(h, w)
    nir = np.where(np.isfinite(true_range), 150.0 + 1800.0 * albedo * (0.3 + 0.7 * lit), 40.0)
    nir = nir + rng.normal(0.0, 1.0, (h, w)) * np.sqrt(nir)

    frame = core.LidarFrame(info)
    frame.field(core.ChanField.RANGE)[:] = range_mm.astype(np.uint32)
    frame.field(core.ChanField.REFLECTIVITY)[:] = np.where(returned, refl, 0).astype(np.uint8)
    frame.field(core.ChanField.SIGNAL)[:] = np.where(returned, np.clip(signal, 0, 65535), 0).astype(np.uint16)
    frame.field(core.ChanField.NEAR_IR)[:] = np.clip(nir, 0, 65535).astype(np.uint16)
    frame.timestamp[:] = column_t_dev_ns.astype(np.uint64)
    frame.measurement_id[:] = np.arange(w, dtype=np.uint16)
    frame.status[:] = STATUS_VALID
    frame.frame_id = int(frame_id) & 0xFFFF
    truth = ScanTruth(range_m=true_range, point_world=hits.point_world.reshape(h, w, 3),
                      is_dynamic=hits.is_dynamic.reshape(h, w), object_id=hits.object_id.reshape(h, w),
                      class_id=hits.class_id.reshape(h, w), world_T_lidar=world_T_lidar,
                      column_t_ns=column_t_ns, range_mm=range_mm, return_status=status, cos_incidence=cos_inc)
    return frame, truth


@njit(cache=True)
def _sweep_rays(world_T_col: np.ndarray, offset: np.ndarray,
                unit_dir: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World ray origins and directions (H,W,3): pixel (u, v) moved by its column's pose world_T_col[v]."""
    h, w = offset.shape[0], offset.shape[1]
    origins = np.empty((h, w, 3))
    dirs = np.empty((h, w, 3))
    for u in range(h):
        for v in range(w):
            for r in range(3):
                a, b, c = world_T_col[v, r, 0], world_T_col[v, r, 1], world_T_col[v, r, 2]
                origins[u, v, r] = (a * offset[u, v, 0] + b * offset[u, v, 1] + c * offset[u, v, 2]
                                    + world_T_col[v, r, 3])
                dirs[u, v, r] = a * unit_dir[u, v, 0] + b * unit_dir[u, v, 1] + c * unit_dir[u, v, 2]
    return origins, dirs


def scan_packets(info: core.SensorInfo, frame: core.LidarFrame) -> list[bytes]:
    """Encode a LidarFrame into its lidar UDP payloads (columns_per_frame / 16 packets) with ouster-sdk."""
    from ouster.sdk import core

    pf = core.PacketFormat(info)
    packets = core.frame_to_packets(frame, pf, info.init_id, int(info.sn))
    out = [bytes(np.asarray(p.buf)) for p in packets]
    expected = info.format.columns_per_frame // info.format.columns_per_packet
    if len(out) != expected or any(len(b) != pf.lidar_packet_size for b in out):
        raise RuntimeError(f"scan_packets produced {len(out)} packets (expected {expected} of "
                           f"{pf.lidar_packet_size} B); check the metadata's columns_per_packet")
    return out
