"""Names and schemas of the windows output, shared by the writer (`stage`) and the read API (`api`).

- `windows/` (Parquet, `WINDOWS_SCHEMA`): one row per window, in time order: `window` (its number in the
  sequence), `sequence`, `split`, `shard`, `index` (row in the shard's arrays), `t_start_ns` / `t_end_ns` (first
  and last slot time), `imu_t0_ns` (first IMU grid time), per frame (lists of `frames`): `scan`, `scan_t_ns`,
  `rgb_frame`, `slot_t_ns`, `event_frame` (row of the events stage's frames table), `gt_frame` (the left RGB
  frame number whose ground-truth labels this slot has, -1 none; `stages.ground_truth.api.read_frame`), and
  `mean_speed_mps`.
- `samples/shard_NNNNN/<array>.npy`: the shard's arrays, first axis = window (`ARRAYS`: name -> what it holds);
  plain .npy files, so that readers memory-map them and read one window without loading the shard.
- `geometry/geometry.npz`: `K_rgb`, `K_events` (3, 3) float64 intrinsics of the square images,
  `lidar_columns` (Wc,) int64 the destaggered range-image columns kept, `pixel_shift_by_row` (H,) int64.
"""

from __future__ import annotations

import pyarrow as pa

STAGE_NAME = "windows"
WINDOWS_TABLE = "windows"
SAMPLES_STREAM = "samples"
GEOMETRY_STREAM = "geometry"
QA_STREAM = "qa"
IMU_CHANNELS = ("accel_x_mps2", "accel_y_mps2", "accel_z_mps2", "gyro_x_radps", "gyro_y_radps", "gyro_z_radps")

ARRAYS = {
    "rgb": "(n, F, 3, S, S) uint8: the left RGB frames, rectified, centred square, area-averaged",
    "events": "(n, F, C, S, S) float16: the left event camera's filter-bank readouts at the slot times",
    "lidar_range_m": "(n, F, H, Wc) float32: deskewed range from the LiDAR origin, forward crop, 0 = no return",
    "imu": "(n, T, 6) float32: accelerometer (m/s^2) then gyroscope (rad/s) in the body frame, uniform grid",
    "first_T_slot": "(n, F, 4, 4) float32: body pose at each slot time in the body frame of the first slot",
    "lin_vel_mps": "(n, F, 3) float32: body-frame linear velocity at the slot times (odometry)",
    "ang_vel_radps": "(n, F, 3) float32: body-frame angular velocity at the slot times (odometry)",
    "speed_mps": "(n, F) float32: body speed at the slot times (odometry)",
    "steer_deg": "(n, F) float32: CAN steering angle at the slot times (NaN: no CAN)",
}

_frames = pa.list_(pa.int64())
WINDOWS_SCHEMA = pa.schema([
    ("window", pa.int64()),
    ("sequence", pa.string()),
    ("split", pa.string()),
    ("shard", pa.int32()),
    ("index", pa.int32()),
    ("t_start_ns", pa.int64()),
    ("t_end_ns", pa.int64()),
    ("imu_t0_ns", pa.int64()),
    ("scan", _frames),
    ("scan_t_ns", _frames),
    ("rgb_frame", _frames),
    ("slot_t_ns", _frames),
    ("event_frame", _frames),
    ("gt_frame", _frames),
    ("mean_speed_mps", pa.float64()),
])


def shard_dir(shard: int) -> str:
    """Directory (relative to the samples stream) of shard number `shard`."""
    return f"shard_{shard:05d}"
