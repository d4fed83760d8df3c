"""`data.h5` of the released layout (REFERENCE_PIPELINE sections 1.4.2-1.4.8, appendix B), group by group, from our
decoded, synced and odometry outputs and the rig bundle. Times are float64 seconds on the main clock.

Released groups written, and where ours differs in meaning (each says so in its attrs):
- `vectornav/`: t, accel (m/s^2), ang_vel (rad/s), sensor frame, from the synced VectorNav table. Not decoded, so
  absent: accel_raw, ang_vel_raw, magnetic, pressure, temperature (their topics are not read by decode).
- `ouster/`: metadata_json; t = each scan's last mapped column time (the reference's end-of-scan stamp); the Ouster
  IMU in its raw units as released (accel in g, ang_vel in deg/s; accel_t = ang_t = the packet's mapped time);
  `imgl_T_ouster`; `odom/` = **our** odometry (not RKO-LIO's): t, map_T_lidart (the LiDAR at t in the world of
  the first scan), lin_vel / ang_vel in the LiDAR frame.
- `img/<side>/`: per video frame j of `img_<side>.mp4`: t (mid-exposure; the reference's is the end of exposure),
  brightness, exposure_time (µs), gain (dB); NaN t for a frame without a main time (counted in attrs);
  intrinsics, dist_coeffs (radtan 4, k3 in attrs), resolution.
- `gps/`: data (N, 7) [lat, lon, alt, cov_xx, cov_yy, cov_zz, status], t.
- `car/`: each (M, 2) float32 [t, value] series whose DBC signal the recording has (`CAR_SIGNALS`); speed in mph.
  The time column is float32 as released (~61 µs resolution at 600 s).
- `calib/`: A_T_B (4, 4) float64 (maps B into A) for every pair of the reference's names whose sensors exist.
Ours, under new names: `ouster/column_t` (N, W) float64 s per-column main times (NaN unmapped), `octo/clock_qa`
(JSON of clock_sync's report), `octo/trajectory/{t, world_T_body}` (our body trajectory).
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import hdf5plugin
import numpy as np

from pipeline.errors import OctoError
from pipeline.rig_bundle import body_T_sensor
from schemas.rig import Rig
from stages.clock_sync import api as synced_api
from stages.decode import api as decoded_api
from stages.export.events_h5 import calibration
from stages.export.names import ReleaseNames
from stages.odometry import api as odometry_api

G_MPS2 = 9.80665
MPH_PER_KPH = 0.6213711922
NS_PER_S = 1e9
# released car/<name>: (DBC signal, scale to the released unit)
CAR_SIGNALS = {
    "steer": ("STEER.STEER_ANGLE", 1.0),
    "steer_rate": ("STEER_RATE.STEER_ANGLE_RATE", 1.0),
    "speed": ("ENGINE_DATA.SPEED", MPH_PER_KPH),
    "pedal": ("ENGINE_DATA.PEDAL_GAS", 1.0),
    "brake_on": ("PEDALS.BRAKE_ON", 1.0),
    "brake_press": ("BRAKE.BRAKE_PRESSURE", 1.0),
}


def seconds(t_ns: np.ndarray) -> np.ndarray:
    """int64 main ns -> float64 main s."""
    return np.asarray(t_ns, np.int64) / NS_PER_S


def write_calib(f: h5py.File, rig: Rig, names: ReleaseNames) -> list[str]:
    """`calib/<A>_T_<B>` for each of the reference's pairs whose sensors the rig has; returns the keys written."""
    group = f.require_group("calib")
    written = []
    for key, (a, b) in names.calib_pairs().items():
        group[key] = np.linalg.inv(body_T_sensor(rig, a)) @ body_T_sensor(rig, b)
        written.append(key)
    group.attrs["convention"] = "A_T_B maps a point in frame B into frame A (4x4, m)"
    # the reference's cal_map names its calibration bags and Kalibr files; ours is the rig bundle
    for key in ("rgb_cal", "imu_cal", "cal_files/rgb_camchain", "cal_files/imu_camchain"):
        group[key] = f"octo rig bundle {rig.name}: rig/rig.yaml (body_T_sensor and camera blocks)"
    return written


def write_vectornav(f: h5py.File, synced: Path, imu: str) -> int:
    """`vectornav/` from the synced VectorNav table; returns the sample count."""
    cols = ["t_ns"] + [f"accel_{a}_mps2" for a in "xyz"] + [f"gyro_{a}_radps" for a in "xyz"]
    t = synced_api.read_synced_table(synced, f"{imu}/imu", cols)
    group = f.require_group("vectornav")
    group["t"] = seconds(t.column("t_ns").to_numpy())
    group["accel"] = np.stack([t.column(c).to_numpy() for c in cols[1:4]], axis=1).astype(np.float32)
    group["ang_vel"] = np.stack([t.column(c).to_numpy() for c in cols[4:7]], axis=1).astype(np.float32)
    group.attrs["frame"] = "the IMU's sensor frame"
    group.attrs["units"] = "t s (main clock), accel m/s^2, ang_vel rad/s"
    group.attrs["octo_absent"] = "accel_raw, ang_vel_raw, magnetic, pressure, temperature: not decoded"
    return t.num_rows


def write_ouster(f: h5py.File, decoded: Path, synced: Path, odometry: Path, traj: odometry_api.Trajectory,
                 rig: Rig, lidar: str, left_rgb: str | None) -> int:
    """`ouster/` (module docstring); `traj` is `odometry`'s trajectory. Returns the scan count."""
    group = f.require_group("ouster")
    group["metadata_json"] = decoded_api.lidar_metadata_json(decoded, lidar)
    index = synced_api.lidar_scan_index(synced, lidar)
    mapped = index.column("n_mapped_columns").to_numpy() > 0
    group["t"] = np.where(mapped, seconds(index.column("last_t_ns").to_numpy()), np.nan)
    group.attrs["t_note"] = "last mapped column's main time of each scan (NaN: no column mapped)"
    _write_ouster_imu(group, synced, lidar)
    body_T_lidar = body_T_sensor(rig, lidar)
    _write_scans(group, decoded, synced, odometry, lidar, index.column("scan").to_numpy(), body_T_lidar)
    if left_rgb is not None:
        group["imgl_T_ouster"] = np.linalg.inv(body_T_sensor(rig, left_rgb)) @ body_T_lidar
    _write_odom(group.require_group("odom"), traj, body_T_lidar)
    return index.num_rows


def _write_ouster_imu(group: h5py.Group, synced: Path, lidar: str) -> None:
    """`accel_t`, `ang_t` (K,) s, `accel` (K, 3) g, `ang_vel` (K, 3) deg/s from the synced Ouster IMU table; K = 0
    (and the attrs say so) for a recording without Ouster IMU packets (e.g. the simulator's)."""
    stream = f"{lidar}/imu"
    if stream in synced_api.synced_tables(synced):
        imu = synced_api.read_synced_table(synced, stream)
        t_s = seconds(imu.column("t_ns").to_numpy())
        accel = np.stack([imu.column(f"accel_{a}_mps2").to_numpy() for a in "xyz"], 1) / G_MPS2
        ang_vel = np.degrees(np.stack([imu.column(f"gyro_{a}_radps").to_numpy() for a in "xyz"], 1))
        note = "accel g, ang_vel deg/s (raw Ouster units, as released); accel_t = ang_t = the packet's main time"
    else:
        t_s, accel, ang_vel = np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
        note = "the recording has no Ouster IMU packets: empty"
    group["accel_t"] = t_s
    group["ang_t"] = t_s
    group["accel"] = accel.astype(np.float32)
    group["ang_vel"] = ang_vel.astype(np.float32)
    group.attrs["imu_note"] = note


def _write_scans(group: h5py.Group, decoded: Path, synced: Path, odometry: Path, lidar: str, scans: np.ndarray,
                 body_T_lidar: np.ndarray) -> None:
    """Per scan, in one pass (one scan in memory): `column_t` (N, W) float64 s, its columns' main times (NaN
    unmapped; ours); `range_pcl` (N, P, 3) int32 mm, `refl_pcl` uint8, `sig_pcl` uint16, `nir_pcl` uint16 (N, P):
    the scan's deskewed valid points (our odometry's, at its reference time) in the LiDAR frame, row-major over the
    staggered image, zero-padded to P = H x W; a scan without a deskewed scan stays all zero (as the reference's
    empty frame). mm are truncated toward zero, as the reference's `(x * 1000).astype(int32)`."""
    deskewed = odometry_api.DeskewedScans(odometry)
    first = decoded_api.read_lidar_scan(decoded, lidar, int(scans[0]))
    n, p, w = scans.size, first.range_mm.size, first.range_mm.shape[1]
    blosc = dict(hdf5plugin.Blosc2(cname="zstd", clevel=5, filters=hdf5plugin.Blosc2.BITSHUFFLE))
    column_t = group.create_dataset("column_t", (n, w), np.float64, chunks=(1, w),
                                    **hdf5plugin.Blosc2(cname="zstd", clevel=5))
    xyz = group.create_dataset("range_pcl", (n, p, 3), np.int32, chunks=(1, p, 3), **blosc)
    fields = {name: group.create_dataset(name, (n, p), dtype, chunks=(1, p), **blosc)
              for name, dtype in (("refl_pcl", np.uint8), ("sig_pcl", np.uint16), ("nir_pcl", np.uint16))}
    R_bl, t_bl = body_T_lidar[:3, :3], body_T_lidar[:3, 3]
    written = 0
    for row, scan in enumerate(scans.tolist()):
        columns = synced_api.lidar_column_times(synced, lidar, int(scan))
        column_t[row] = np.where(columns.mapped, seconds(columns.t_ns), np.nan)
        try:
            d = deskewed[int(scan)]
        except KeyError:
            continue
        raw = decoded_api.read_lidar_scan(decoded, lidar, int(scan))
        valid = d.valid.ravel()
        k = int(np.count_nonzero(valid))
        points = (d.xyz_body_m.reshape(-1, 3)[valid].astype(np.float64) - t_bl) @ R_bl
        padded = np.zeros((p, 3), np.int32)
        padded[:k] = (points * 1000.0).astype(np.int32)
        xyz[row] = padded
        for name, values in (("refl_pcl", raw.reflectivity), ("sig_pcl", raw.signal), ("nir_pcl", raw.nir)):
            out = np.zeros(p, fields[name].dtype)
            if values is not None:
                out[:k] = values.ravel()[valid]
            fields[name][row] = out
        written += 1
    group.attrs["pcl_note"] = ("octo deskewed points (stages/odometry) in the LiDAR frame at the scan's reference "
                               f"time; {n - written} of {n} scans without a deskewed scan are all zero")


def _write_odom(group: h5py.Group, traj: odometry_api.Trajectory, body_T_lidar: np.ndarray) -> None:
    """Our trajectory as the LiDAR's pose and velocities (the released `ouster/odom` names)."""
    t_ns, world_T_body = traj.t_ns, traj.world_T_body
    lin_body, ang_body = traj.velocities_at(t_ns)
    R_bl, p_bl = body_T_lidar[:3, :3], body_T_lidar[:3, 3]
    group["t"] = seconds(t_ns)
    group["map_T_lidart"] = world_T_body @ body_T_lidar
    group["lin_vel"] = (lin_body + np.cross(ang_body, p_bl)) @ R_bl  # v_lidar = R_bl^T (v_body + w x p_bl)
    group["ang_vel"] = ang_body @ R_bl
    group.attrs["source"] = ("octo odometry (LiDAR-inertial, stages/odometry), not RKO-LIO: map = the body frame at "
                             "the first scan; velocities in the LiDAR frame, m/s and rad/s")


def write_images(f: h5py.File, decoded: Path, synced: Path, rig: Rig, sensor: str, side: str) -> int:
    """`img/<side>/` per video frame (module docstring); returns the frames without a main time."""
    frames = decoded_api.video_frames(decoded, sensor)
    n = frames.num_rows  # row i is frame i of the video
    t = np.full(n, np.nan)
    on_main = synced_api.read_synced_table(synced, f"{sensor}/frames", ["frame", "t_ns"])
    t[on_main.column("frame").to_numpy()] = seconds(on_main.column("t_ns").to_numpy())
    group = f.require_group(f"img/{side}")
    group["t"] = t
    for name, column, dtype in (("brightness", "brightness", np.int16), ("exposure_time", "exposure_time_us",
                                np.uint32), ("gain", "gain_db", np.float32)):
        group[name] = np.nan_to_num(frames.column(column).to_numpy(zero_copy_only=False)).astype(dtype)
    camera = rig.sensors[sensor].camera
    if camera is None:
        raise OctoError(f"rig.yaml: sensors.{sensor} has no camera calibration; the release needs its intrinsics")
    calibration(group, camera)
    unmapped = int(np.count_nonzero(np.isnan(t)))
    group.attrs["t_note"] = "mid-exposure main time (the reference's is the end of exposure); NaN: no main time"
    group.attrs["frames_without_main_time"] = unmapped
    return unmapped


def write_gps(f: h5py.File, synced: Path, stream: str) -> int:
    """`gps/` from the synced NavSatFix table; returns the fix count."""
    t = synced_api.read_synced_table(synced, stream)
    cov = np.stack(t.column("position_covariance_m2").to_numpy(zero_copy_only=False)).reshape(-1, 9)
    group = f.require_group("gps")
    group["t"] = seconds(t.column("t_ns").to_numpy())
    group["data"] = np.column_stack([t.column("latitude_deg").to_numpy(), t.column("longitude_deg").to_numpy(),
                                     t.column("altitude_m").to_numpy(), cov[:, 0], cov[:, 4], cov[:, 8],
                                     t.column("status").to_numpy().astype(np.float64)])
    group.attrs["columns"] = "lat deg, lon deg, alt m, cov_xx, cov_yy, cov_zz m^2 (ENU), NavSatStatus status"
    return t.num_rows


def write_car(f: h5py.File, synced: Path, stream: str) -> list[str]:
    """`car/<name>` (M, 2) float32 [t, value] for each `CAR_SIGNALS` entry the CAN table has; returns the names."""
    table = synced_api.read_synced_table(synced, stream)
    group = f.require_group("car")
    written = []
    for name, (signal, scale) in CAR_SIGNALS.items():
        if signal not in table.column_names:
            continue
        v = table.column(signal).to_numpy(zero_copy_only=False).astype(np.float64)
        keep = np.isfinite(v)
        t_s = seconds(table.column("t_ns").to_numpy()[keep])
        group[name] = np.column_stack([t_s, v[keep] * scale]).astype(np.float32)
        written.append(name)
    group.attrs["speed_units"] = "mph"
    group.attrs["t_note"] = "column 0: main-clock s as float32, as released (~61 µs resolution at 600 s)"
    return written


def write_ours(f: h5py.File, synced: Path, traj: odometry_api.Trajectory) -> None:
    """`octo/clock_qa` (clock_sync's per-sensor report as JSON) and `octo/trajectory/{t, world_T_body}` (our body
    trajectory at its knots, float64: the released `ouster/odom` is the LiDAR's)."""
    group = f.require_group("octo")
    group["clock_qa"] = json.dumps(synced_api.clock_report(synced), sort_keys=True, default=str)
    group["trajectory/t"] = seconds(traj.t_ns)
    group["trajectory/world_T_body"] = traj.world_T_body
    group["trajectory"].attrs["frame"] = "body (x forward, y left, z up); world = the body at the first scan"
