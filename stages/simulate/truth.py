"""Truth written next to the bag: trajectory, clock maps, Teensy pulses, and the folder's README.

Per-sensor truth tables (IMU, frames, events, triggers, GPS, CAN, LiDAR scans) are appended by the publishers
while they run; this module writes what is known for the whole run at the end.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from pipeline.shards import ShardWriter
from schemas.units import NS_PER_MS, NS_PER_S
from stages.simulate.context import SimContext

TRAJECTORY_RATE_HZ = 1000.0

TRAJECTORY = pa.schema(
    [("t_ns", pa.int64())]
    + [(f"world_T_body_{r}{c}", pa.float64()) for r in range(3) for c in range(4)]
    + [(f"{q}_{a}", pa.float64()) for q in ("velocity_body_mps", "angular_velocity_body_radps",
                                             "velocity_world_mps") for a in "xyz"]
)
CLOCK_MAP = pa.schema([("t_dev_ns", pa.int64()), ("t_ns", pa.int64())])
PULSES = pa.schema([("line", pa.string()), ("second", pa.int64()), ("k", pa.int8()), ("rise_ns", pa.int64()),
                    ("fall_ns", pa.int64())])

README = """# truth/

Ground truth of this simulated recording. Times are int64 ns: `t_ns` on the main clock (0 = the first coded
PPS, the Teensy's output edges define it), `t_dev_ns` on a device's own clock. Frames: `a_T_b` maps points in
frame b to frame a; world is z up (x east, y north) with its origin at the start pose; body is x forward, y left,
z up; camera optical frames are x right, y down, z forward. Parquet directories hold `part-*.parquet` files.

| path | content |
|---|---|
| `trajectory/` | at 1 kHz from the recording's start to the first ms at or after the last sample any sensor takes (a scan started before the end fires its last columns up to a scan period later; past the end of the drive the car rests): `t_ns`, `world_T_body_RC` (rows 0-2 of the 4x4 pose), body and world velocity (m/s), body angular velocity (rad/s) |
| `clocks/<sensor>/` | the exact clock map as knots (`t_dev_ns`, `t_ns`), piecewise linear between knots. Sensors: imu (VectorNav timestartup), lidar (Ouster oscillator before its first sync pulse), cameras (FLIR camera_time), event cameras (sensor µs clock, as ns), host (bag record clock, Unix epoch) |
| `clocks/lidar_locked.json` | the Ouster's pulse-locked timestamp model after lock: `locked` (false: it never saw a sync pulse, fault `lidar_sync_unplugged`), `second_offset` (t_dev = (s + second_offset) s at pulse s), lock time, and the pulse detection times; before the lock its timestamps are the oscillator's (`clocks/lidar/`) |
| `pulses/` | every Teensy pulse: `line` (EVENT, LIDAR, IMU, RGB_1HZ; RGB_L is the 100 Hz trigger, listed in frames/), main `second`, code `k` (0..6, -1 plain, -2 spurious fault), `rise_ns`, `fall_ns` |
| `imu/` | per VectorNav sample: `t_ns`, `t_dev_ns`, `recorded` (false if dropped by a fault), true and measured specific force (m/s^2, IMU = body frame) and angular rate (rad/s), biases |
| `<cam>/frames/` | per FLIR frame: `frame` index (= video pts), `t_trigger_ns` (exposure start), `t_mid_ns` (render time), `camera_time_ns` (camera clock, end of exposure, as recorded), `exposure_us`, `line_status`, `header_stamp_ns` |
| `<cam>/depth_flow/` | at the LiDAR's sample times, for every RGB and every event camera: for each scan, the left RGB camera's frame whose `t_mid_ns` is nearest the scan's last column (`lidar/index` `last_column_t_ns`; one per scan, none when no frame is within 50 ms), `frame_NNNNNN.npz` with NNNNNN that left RGB frame's index for every camera. Rendered at the left frame's `t_mid_ns` in the camera's rectified camera (`pipeline.camera_geometry.rectified_cameras` on `rig/rig.yaml`, mode auto: Bouguet for a left/right pair of a kind, else the undistorted camera with R = I): `depth_m` (H,W) float32 z-depth (inf = no hit), `flow_px` (H,W,2) float32 forward flow to `t_next_ns` (the next left RGB frame's `t_mid_ns`) into the same rectified camera then (NaN behind it), `dynamic_mask` (H,W) bool, `world_T_rect` (4,4) pose of the rectified camera at `t_ns`, `K` (3,3) rectified intrinsics (px), `rect_R_cam` (3,3) camera optical frame -> rectified frame, `t_ns`, `t_next_ns`, `frame` |
| `<event_cam>/cd/` | the true CD event stream before encoding: `t_ns` (main), `t_us` (sensor µs, what a decoder must output), `x`, `y`, `p` (1 = ON), `is_noise` |
| `<event_cam>/trigger/` | the true external-trigger events: `t_ns`, `t_us`, `edge` (as encoded: 0 = line rising, the input is inverted), `id`, main `second`, code `k` |
| `lidar/scans/` | per scan (`scan_NNNNNN.npz`), staggered and in measurement order like the packets: `range_m` (H,W) float32 the exact ray-cast range along each beam (m; inf = no surface; noise-free, may lie beyond the range limit), `range_mm` (H,W) uint32 what the packets hold (the noisy reading, mm, 0 = no return), `return_status` (H,W) uint8 why a pixel has a return or not (0 returned, 1 no surface, 2 true or noisy range outside 0.5-120 m, 3 incidence beyond the grazing cutoff, 4 random drop-out), `column_t_ns` (main), `column_t_dev_ns` (Ouster timestamps as recorded, free-running before the lock), `frame_id`, `dynamic_mask` |
| `lidar/index/` | per scan: `frame_id`, first/last column `t_ns`, number of packets, packets recorded |
| (LiDAR noise) | the packets' ranges are not exact: `range_mm - 1000 * range_m` is the sensor's noise (Gaussian, 1.5 cm std up to 20 m, 3 cm beyond, plus the 1 mm rounding; the model and its datasheet source are in the simulate manifest's `params.preset.lidar.noise` and `stages.simulate.presets.LidarNoise`) |
| `gps/` | per fix: `t_ns`, `recorded`, true ENU position of the roof antenna (m), the reported latitude/longitude/altitude |
| `can/` | per CAN frame: `t_ns`, `frame_id`, every signal as `MESSAGE.SIGNAL` in DBC units (NaN for other messages) |
| `faults.json` | what each injected fault did (seconds, message times, spans, byte offsets) |
"""


def write_truth(shards: ShardWriter, ctx: SimContext, scene: object | None) -> None:
    """Write the run-wide truth (trajectory, clock maps, pulses, README)."""
    traj = ctx.trajectory
    table = shards.table("truth/trajectory", TRAJECTORY)
    step, chunk = NS_PER_MS, 2 * NS_PER_S  # 1 kHz, in 2 s chunks (trajectory cost is samples x ramps)
    # to the first ms at or after the last sample any sensor takes (after t_end_ns the car rests where it stopped)
    t_stop_ns = ctx.t_start_ns + -(-(ctx.last_measurement_ns - ctx.t_start_ns) // step) * step
    for t0 in range(ctx.t_start_ns, t_stop_ns + 1, chunk):
        t_ns = np.arange(t0, min(t0 + chunk, t_stop_ns + 1), step, dtype=np.int64)
        pose = traj.world_T_body(t_ns)
        cols: dict[str, np.ndarray] = {"t_ns": t_ns}
        for r in range(3):
            for c in range(4):
                cols[f"world_T_body_{r}{c}"] = pose[:, r, c]
        for name, arr in (("velocity_body_mps", traj.velocity_body_mps(t_ns)),
                          ("angular_velocity_body_radps", traj.angular_velocity_body_radps(t_ns)),
                          ("velocity_world_mps", traj.velocity_world_mps(t_ns))):
            for a, axis in enumerate("xyz"):
                cols[f"{name}_{axis}"] = arr[:, a]
        table.append(cols)
    for name, clock in ctx.clocks.items():
        t_dev, t_main = clock.knots()
        shards.table(f"truth/clocks/{name}", CLOCK_MAP).append({"t_dev_ns": t_dev, "t_ns": t_main})
    pulses = shards.table("truth/pulses", PULSES)
    for line, e in ctx.edges.items():
        if line == "RGB_L":
            continue
        pulses.append({"line": np.full(e.rise_ns.size, line, dtype=object), "second": e.second, "k": e.k,
                       "rise_ns": e.rise_ns, "fall_ns": e.fall_ns})
    readme = shards.add_file("truth", "README.md")
    readme.write_text(README)
