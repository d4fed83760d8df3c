# The released OctoSense HDF5 layout (one sequence), as data. Read by pipeline/release_schema.py.
#
# Source: shared/reference/REFERENCE_PIPELINE.md
#   section 0.2      internal vs released file names (<bag>.h5 -> data.h5, <bag>_events.h5 -> events.h5,
#                    <bag>_gt.h5 -> rgb_left_rect_depth.h5; flow.h5 is derived, its layout is the one derive_flow writes)
#   sections 1.4.1-1.4.8  what each group of data.h5 / events.h5 holds, dtypes, units, compression
#   section 4.6      rgb_left_rect_depth.h5;  section 4.7  flow.h5;  section 5.2  the fused_traj attributes
#   Appendix B       the consolidated schema (data mode with LIO); where it and section 1.4 differ, see the
#                    comments below
#
# Conventions:
#   * A_T_B is a 4x4 float64 transform that maps points in frame B to frame A; translations in metres.
#   * Times are float64 seconds on the main clock (the Teensy coded PPS) unless `unit` says otherwise
#     (events: uint64 microseconds on the main clock).
#   * car/* tables keep their time in column 0 as float32 seconds (section 1.4.7); `unit` is the unit of the
#     value columns.
#
# Fields of a dataset:
#   dtype     numpy name (float64, float32, int64, int32, int16, uint64, uint32, uint16, uint8) or `string`
#             (an h5py string dataset)
#   shape     one entry per axis: an integer (a fixed length), a symbol, or "*" (any length). A symbol must have
#             the same length in every dataset of the same HDF5 group that uses it (all vectornav/* share M).
#             Lengths that depend on the sensor's resolution are symbols (P, H, W) so that reduced-resolution
#             sequences validate; the OctoSense rig's values are given in `meaning`.
#   unit      s, us, g, deg/s, m/s^2, rad/s, m, m/s, mph, mm, cm, px, Pa, degC, Gauss, dB, deg, %, "" for none
#   required  false for what exists only with some sensors, platforms or recordings
#   compression  (optional) how the reference writes it: filter, chunk shape, shuffle; a hint for writers,
#                not checked by the validator
# attrs: group or dataset path ("/" is the file's root group) -> attribute name -> {kind: number|string, ...};
#   checked only where their group exists.
# A file's `required`: data.h5 and events.h5 exist for every sequence; the depth and flow files may not.

files:
  data.h5:
    required: true
    datasets:
      # --- calib/ (section 1.4.8; Appendix B). Section 5.2 notes that some sequences were fused without
      # calib/imgl_T_imu; the camera-chain entries are still required here because every released sequence is
      # processed with a cal_map (rgb_cal and imu_cal are asserted present when calibration is written).
      calib/imu_cal: {dtype: string, shape: [], unit: "", required: true, meaning: "cal_map entry: the IMU-camera calibration bag id"}
      calib/rgb_cal: {dtype: string, shape: [], unit: "", required: true, meaning: "cal_map entry: the camera-chain calibration bag id"}
      calib/lidar_cal: {dtype: string, shape: [], unit: "", required: false, meaning: "cal_map entry: the Ouster metadata JSON name"}
      calib/cal_files/rgb_camchain: {dtype: string, shape: [], unit: "", required: true, meaning: "path of the Kalibr 4-camera chain YAML"}
      calib/cal_files/imu_camchain: {dtype: string, shape: [], unit: "", required: true, meaning: "path of the Kalibr IMU-camera chain YAML"}
      calib/cal_files/lidar_extrinsics: {dtype: string, shape: [], unit: "", required: false, meaning: "path of the LiDAR-camera extrinsics YAML"}
      calib/cal_files/ir_calib: {dtype: string, shape: [], unit: "", required: false, meaning: "path of the infrared calibration JSON"}
      calib/cal_files/lidar_metadata: {dtype: string, shape: [], unit: "", required: false, meaning: "path of the Ouster metadata JSON"}
      calib/imgr_T_imu: {dtype: float64, shape: [4, 4], unit: m, required: false, meaning: "IMU -> right RGB camera"}
      calib/imgl_T_imu: {dtype: float64, shape: [4, 4], unit: m, required: true, meaning: "IMU -> left RGB camera"}
      # Pairs with a right camera exist only on rigs that have one (the mini rig has a left RGB and a left event
      # camera): optional.
      calib/imgl_T_imgr: {dtype: float64, shape: [4, 4], unit: m, required: false, meaning: "right RGB camera -> left RGB camera"}
      calib/evr_T_imgl: {dtype: float64, shape: [4, 4], unit: m, required: false, meaning: "left RGB camera -> right event camera"}
      calib/evl_T_evr: {dtype: float64, shape: [4, 4], unit: m, required: false, meaning: "right event camera -> left event camera"}
      calib/evl_T_imgr: {dtype: float64, shape: [4, 4], unit: m, required: false, meaning: "right RGB camera -> left event camera"}
      calib/evl_T_imgl: {dtype: float64, shape: [4, 4], unit: m, required: true, meaning: "left RGB camera -> left event camera"}
      calib/evl_T_evl: {dtype: float64, shape: [4, 4], unit: m, required: true, meaning: "left event camera -> itself (identity)"}
      calib/ir_T_imgl: {dtype: float64, shape: [4, 4], unit: m, required: false, meaning: "left RGB camera -> infrared camera"}
      calib/imgl_T_ir: {dtype: float64, shape: [4, 4], unit: m, required: false, meaning: "infrared camera -> left RGB camera"}

      # --- car/ (section 1.4.7): CAN signals, float32, column 0 = main-clock time (s, float32). Only on the car
      # platform (the rig also records on a quadruped). Appendix B writes (M, 2) for every table, but each comes
      # from its own CAN message and rate: tables decoded from the same message share a symbol.
      car/steer: {dtype: float32, shape: [M_steer, 2], unit: deg, required: false, meaning: "[t, STEER_ANGLE] (CAN id 130)"}
      car/brake_on: {dtype: float32, shape: [M_pedals, 2], unit: "", required: false, meaning: "[t, BRAKE_ON 0/1] (CAN id 357)"}
      car/pedal: {dtype: float32, shape: [M_engine, 2], unit: "%", required: false, meaning: "[t, PEDAL_GAS] (CAN id 514)"}
      car/speed: {dtype: float32, shape: [M_engine, 2], unit: mph, required: false, meaning: "[t, vehicle SPEED] (CAN id 514, kph converted to mph)"}
      car/steer_rate: {dtype: float32, shape: [M_steer_rate, 2], unit: deg/s, required: false, meaning: "[t, STEER_ANGLE_RATE] (CAN id 577)"}
      car/brake_press: {dtype: float32, shape: [M_brake, 2], unit: "", required: false, meaning: "[t, BRAKE_PRESSURE in raw DBC units] (CAN id 120)"}
      car/wheels: {dtype: float32, shape: [M_wheels, 5], unit: mph, required: false, meaning: "[t, FL, FR, RL, RR wheel speeds] (CAN id 533)"}
      car/vcc: {dtype: float32, shape: [M_brake, 3], unit: m/s^2, required: false, meaning: "[t, VEHICLE_ACC_X, VEHICLE_ACC_Y] (CAN id 120)"}
      # car/radar/track_{1..6}/ (CAN ids 865-870, mazda_radar.dbc): raw DBC integers, one group per track
      car/radar/track_1/t: {dtype: float64, shape: [R], unit: s, required: false, meaning: "radar track 1 message time"}
      car/radar/track_1/dist: {dtype: uint16, shape: [R], unit: "", required: false, meaning: "radar track 1 DIST_OBJ raw u12 (4095 = no track)"}
      car/radar/track_1/ang: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 1 ANG_OBJ raw s12"}
      car/radar/track_1/vrel: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 1 RELV_OBJ raw s11"}
      car/radar/track_2/t: {dtype: float64, shape: [R], unit: s, required: false, meaning: "radar track 2 message time"}
      car/radar/track_2/dist: {dtype: uint16, shape: [R], unit: "", required: false, meaning: "radar track 2 DIST_OBJ raw u12 (4095 = no track)"}
      car/radar/track_2/ang: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 2 ANG_OBJ raw s12"}
      car/radar/track_2/vrel: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 2 RELV_OBJ raw s11"}
      car/radar/track_3/t: {dtype: float64, shape: [R], unit: s, required: false, meaning: "radar track 3 message time"}
      car/radar/track_3/dist: {dtype: uint16, shape: [R], unit: "", required: false, meaning: "radar track 3 DIST_OBJ raw u12 (4095 = no track)"}
      car/radar/track_3/ang: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 3 ANG_OBJ raw s12"}
      car/radar/track_3/vrel: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 3 RELV_OBJ raw s11"}
      car/radar/track_4/t: {dtype: float64, shape: [R], unit: s, required: false, meaning: "radar track 4 message time"}
      car/radar/track_4/dist: {dtype: uint16, shape: [R], unit: "", required: false, meaning: "radar track 4 DIST_OBJ raw u12 (4095 = no track)"}
      car/radar/track_4/ang: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 4 ANG_OBJ raw s12"}
      car/radar/track_4/vrel: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 4 RELV_OBJ raw s11"}
      car/radar/track_5/t: {dtype: float64, shape: [R], unit: s, required: false, meaning: "radar track 5 message time"}
      car/radar/track_5/dist: {dtype: uint16, shape: [R], unit: "", required: false, meaning: "radar track 5 DIST_OBJ raw u12 (4095 = no track)"}
      car/radar/track_5/ang: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 5 ANG_OBJ raw s12"}
      car/radar/track_5/vrel: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 5 RELV_OBJ raw s11"}
      car/radar/track_6/t: {dtype: float64, shape: [R], unit: s, required: false, meaning: "radar track 6 message time"}
      car/radar/track_6/dist: {dtype: uint16, shape: [R], unit: "", required: false, meaning: "radar track 6 DIST_OBJ raw u12 (4095 = no track)"}
      car/radar/track_6/ang: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 6 ANG_OBJ raw s12"}
      car/radar/track_6/vrel: {dtype: int16, shape: [R], unit: "", required: false, meaning: "radar track 6 RELV_OBJ raw s11"}

      # --- fused_traj/ (section 5.2): LIO + GPS + gyro pose graph; skipped (non-fatal) for some sequences
      fused_traj/t: {dtype: float64, shape: [N], unit: s, required: false, meaning: "keyframe time (non-uniform)"}
      fused_traj/T_world_lidar: {dtype: float64, shape: [N, 4, 4], unit: m, required: false, meaning: "lidar -> world (UTM-relative, origin at the first valid GPS fix)"}

      # --- gps/ (section 1.4.6)
      gps/data: {dtype: float64, shape: [N, 7], unit: "", required: true, meaning: "[lat deg, lon deg, alt m, cov_xx m^2, cov_yy m^2, cov_zz m^2, NavSatStatus -1..2]"}
      gps/t: {dtype: float64, shape: [N], unit: s, required: true, meaning: "fix time (header stamp through the system-clock filter)"}
      gps/velocity_enu: {dtype: float64, shape: [M, 3], unit: m/s, required: false, meaning: "receiver velocity, east-north-up"}
      gps/velocity_t: {dtype: float64, shape: [M], unit: s, required: false, meaning: "receiver velocity time"}

      # --- img/left|right/ (section 1.4.2): per frame of img_<side>.mp4; the right camera is not always present
      img/left/t: {dtype: float64, shape: [F], unit: s, required: true, meaning: "left RGB frame time (camera_time: end of exposure)"}
      img/left/brightness: {dtype: int16, shape: [F], unit: "", required: true, meaning: "left RGB driver brightness per frame"}
      img/left/exposure_time: {dtype: uint32, shape: [F], unit: us, required: true, meaning: "left RGB exposure per frame"}
      img/left/gain: {dtype: float32, shape: [F], unit: dB, required: true, meaning: "left RGB gain per frame"}
      img/left/intrinsics: {dtype: float64, shape: [3, 3], unit: px, required: true, meaning: "left RGB camera matrix K"}
      img/left/dist_coeffs: {dtype: float64, shape: [4], unit: "", required: true, meaning: "left RGB radtan distortion [k1, k2, p1, p2]"}
      img/left/resolution: {dtype: int32, shape: [2], unit: px, required: true, meaning: "left RGB [width, height] (1920, 1456 on the rig)"}
      img/right/t: {dtype: float64, shape: [F], unit: s, required: false, meaning: "right RGB frame time (camera_time: end of exposure)"}
      img/right/brightness: {dtype: int16, shape: [F], unit: "", required: false, meaning: "right RGB driver brightness per frame"}
      img/right/exposure_time: {dtype: uint32, shape: [F], unit: us, required: false, meaning: "right RGB exposure per frame"}
      img/right/gain: {dtype: float32, shape: [F], unit: dB, required: false, meaning: "right RGB gain per frame"}
      img/right/intrinsics: {dtype: float64, shape: [3, 3], unit: px, required: false, meaning: "right RGB camera matrix K"}
      img/right/dist_coeffs: {dtype: float64, shape: [4], unit: "", required: false, meaning: "right RGB radtan distortion [k1, k2, p1, p2]"}
      img/right/resolution: {dtype: int32, shape: [2], unit: px, required: false, meaning: "right RGB [width, height] (1920, 1456 on the rig)"}

      # --- infrared/ (section 1.4.3): thermal camera, not hardware-synced; calibration only where an IR calibration exists
      infrared/t: {dtype: float64, shape: [F], unit: s, required: false, meaning: "thermal frame time (bag record time through the system-clock filter)"}
      infrared/intrinsics: {dtype: float64, shape: [3, 3], unit: px, required: false, meaning: "thermal camera matrix K (native 320x256)"}
      infrared/dist_coeffs: {dtype: float64, shape: [4], unit: "", required: false, meaning: "thermal distortion [k1, k2, 0, 0]"}
      infrared/resolution: {dtype: int32, shape: [2], unit: px, required: false, meaning: "thermal [width, height] (320, 256)"}

      # --- ouster/ (section 1.4.4, LIO layout; the raw fallback layout with ouster/t (N, 2) is not released)
      ouster/metadata_json: {dtype: string, shape: [], unit: "", required: true, meaning: "Ouster sensor metadata (JSON text)"}
      ouster/t: {dtype: float64, shape: [N], unit: s, required: true, meaning: "scan time (end of scan, the deskew reference)"}
      ouster/range_pcl:
        {dtype: int32, shape: [N, P, 3], unit: mm, required: true, meaning: "deskewed points x, y, z in the lidar frame, zero-padded (P = 131072 = 64x2048 on the rig)",
         compression: {filter: blosc2_zstd_5, chunks: [1, P, 3], shuffle: bit}}
      ouster/refl_pcl:
        {dtype: uint8, shape: [N, P], unit: "", required: true, meaning: "reflectivity per point, zero-padded",
         compression: {filter: blosc2_zstd_5, chunks: [1, P], shuffle: bit}}
      ouster/sig_pcl:
        {dtype: uint16, shape: [N, P], unit: "", required: true, meaning: "signal per point, zero-padded",
         compression: {filter: blosc2_zstd_5, chunks: [1, P], shuffle: bit}}
      ouster/nir_pcl:
        {dtype: uint16, shape: [N, P], unit: "", required: true, meaning: "near-infrared per point, zero-padded",
         compression: {filter: blosc2_zstd_5, chunks: [1, P], shuffle: bit}}
      # Ouster IMU: raw Ouster units (g, deg/s), not converted (section 1.4.4; the notebook's m/s^2, rad/s is wrong)
      ouster/accel_t: {dtype: float64, shape: [K], unit: s, required: true, meaning: "Ouster IMU accelerometer sample time"}
      ouster/ang_t: {dtype: float64, shape: [K], unit: s, required: true, meaning: "Ouster IMU gyroscope sample time"}
      ouster/accel: {dtype: float32, shape: [K, 3], unit: g, required: true, meaning: "Ouster IMU linear acceleration, IMU frame"}
      ouster/ang_vel: {dtype: float32, shape: [K, 3], unit: deg/s, required: true, meaning: "Ouster IMU angular rate, IMU frame"}
      ouster/imgl_T_ouster: {dtype: float64, shape: [4, 4], unit: m, required: true, meaning: "lidar -> left RGB camera"}
      ouster/ir_T_ouster: {dtype: float64, shape: [4, 4], unit: m, required: false, meaning: "lidar -> infrared camera"}
      # ouster/odom/ (section 5.1): RKO-LIO at scan rate, same instants as ouster/t; map = pose of the first scan
      ouster/odom/t: {dtype: float64, shape: [N], unit: s, required: true, meaning: "LIO pose time (end of scan)"}
      ouster/odom/map_T_lidart: {dtype: float64, shape: [N, 4, 4], unit: m, required: true, meaning: "lidar at t -> LIO map (first scan = identity, not gravity-aligned)"}
      ouster/odom/lin_vel: {dtype: float64, shape: [N, 3], unit: m/s, required: true, meaning: "body-frame (lidar) linear velocity"}
      ouster/odom/ang_vel: {dtype: float64, shape: [N, 3], unit: rad/s, required: true, meaning: "body-frame (lidar) angular velocity"}
      # ouster/hf_odom/: the same at the Ouster IMU rate (~100 Hz), IMU-propagated between scans
      ouster/hf_odom/t: {dtype: float64, shape: [N], unit: s, required: false, meaning: "high-rate LIO pose time"}
      ouster/hf_odom/map_T_lidart: {dtype: float64, shape: [N, 4, 4], unit: m, required: false, meaning: "lidar at t -> LIO map, high rate"}
      ouster/hf_odom/lin_vel: {dtype: float64, shape: [N, 3], unit: m/s, required: false, meaning: "body-frame (lidar) linear velocity, high rate"}
      ouster/hf_odom/ang_vel: {dtype: float64, shape: [N, 3], unit: rad/s, required: false, meaning: "body-frame (lidar) angular velocity, high rate"}

      # --- vectornav/ (section 1.4.5): VN-100 at 400 Hz, sensor frame
      vectornav/t: {dtype: float64, shape: [M], unit: s, required: true, meaning: "VN-100 sample time (timestartup through the IMU clock filter)"}
      vectornav/accel: {dtype: float32, shape: [M, 3], unit: m/s^2, required: true, meaning: "bias-compensated linear acceleration"}
      vectornav/ang_vel: {dtype: float32, shape: [M, 3], unit: rad/s, required: true, meaning: "bias-compensated angular rate"}
      # The uncompensated IMU, magnetometer, barometer and temperature come from VectorNav topics octo's decode does
      # not read (and the simulator does not publish): optional here, absent from octo's exports.
      vectornav/accel_raw: {dtype: float32, shape: [M, 3], unit: m/s^2, required: false, meaning: "uncompensated linear acceleration"}
      vectornav/ang_vel_raw: {dtype: float32, shape: [M, 3], unit: rad/s, required: false, meaning: "uncompensated angular rate"}
      vectornav/magnetic: {dtype: float32, shape: [M, 3], unit: Gauss, required: false, meaning: "magnetic field"}
      vectornav/pressure: {dtype: float32, shape: [M], unit: Pa, required: false, meaning: "barometric pressure"}
      vectornav/temperature: {dtype: float32, shape: [M], unit: degC, required: false, meaning: "IMU temperature"}
    attrs:
      fused_traj:  # section 5.2 step 13
        frame: {kind: string, required: true, meaning: "world (UTM-relative; origin = first valid GPS fix)"}
        reference_point: {kind: string, required: true, meaning: "lidar, or antenna when the lever arm is zero"}
        lever_xyz_lidar_m: {kind: number, required: true, meaning: "lidar -> GPS antenna lever arm, lidar frame, m (3 values)"}
        epsg: {kind: number, required: true, meaning: "EPSG code of the UTM projection (32618)"}
        utm_zone: {kind: number, required: true, meaning: "UTM zone number"}
        hemisphere: {kind: string, required: true, meaning: "UTM hemisphere (N or S)"}
        origin_easting_m: {kind: number, required: true, meaning: "UTM easting of the world origin, m"}
        origin_northing_m: {kind: number, required: true, meaning: "UTM northing of the world origin, m"}
        origin_alt_m: {kind: number, required: true, meaning: "altitude of the world origin, m"}
        gps_residual_rms_horiz_m: {kind: number, required: true, meaning: "RMS horizontal GPS residual after the solve, m"}
        gps_residual_horiz_p90_m: {kind: number, required: true, meaning: "90th percentile horizontal GPS residual, m"}
        confidence_tier: {kind: string, required: true, meaning: "RTK_fixed_cm, float_dm or single_m"}

  events.h5:
    required: true
    datasets:
      # --- ev/left|right/ (section 1.4.1): events in main-clock microseconds; calibration from the Kalibr chain.
      # x, y, t, p: 1-D, chunks of 500000, Blosc2 zstd level 5 (bitshuffle; t byte-shuffle); ms_to_idx uncompressed.
      ev/left/x:
        {dtype: uint16, shape: [E], unit: px, required: true, meaning: "left event column",
         compression: {filter: blosc2_zstd_5, chunks: [500000], shuffle: bit}}
      ev/left/y:
        {dtype: uint16, shape: [E], unit: px, required: true, meaning: "left event row",
         compression: {filter: blosc2_zstd_5, chunks: [500000], shuffle: bit}}
      ev/left/t:
        {dtype: uint64, shape: [E], unit: us, required: true, meaning: "left event time, main clock (truncated to us)",
         compression: {filter: blosc2_zstd_5, chunks: [500000], shuffle: byte}}
      ev/left/p:
        {dtype: uint8, shape: [E], unit: "", required: true, meaning: "left event polarity (0 = OFF, 1 = ON)",
         compression: {filter: blosc2_zstd_5, chunks: [500000], shuffle: bit}}
      ev/left/ms_to_idx: {dtype: uint64, shape: ["*"], unit: "", required: true, meaning: "index of the first left event with t >= k ms (length floor(t_last / 1000) + 1)"}
      ev/left/intrinsics: {dtype: float64, shape: [3, 3], unit: px, required: true, meaning: "left event camera matrix K"}
      ev/left/dist_coeffs: {dtype: float64, shape: [4], unit: "", required: true, meaning: "left event radtan distortion [k1, k2, p1, p2]"}
      ev/left/resolution: {dtype: int32, shape: [2], unit: px, required: true, meaning: "left event sensor [width, height] (640, 480)"}
      ev/right/x:
        {dtype: uint16, shape: [E], unit: px, required: false, meaning: "right event column",
         compression: {filter: blosc2_zstd_5, chunks: [500000], shuffle: bit}}
      ev/right/y:
        {dtype: uint16, shape: [E], unit: px, required: false, meaning: "right event row",
         compression: {filter: blosc2_zstd_5, chunks: [500000], shuffle: bit}}
      ev/right/t:
        {dtype: uint64, shape: [E], unit: us, required: false, meaning: "right event time, main clock (truncated to us)",
         compression: {filter: blosc2_zstd_5, chunks: [500000], shuffle: byte}}
      ev/right/p:
        {dtype: uint8, shape: [E], unit: "", required: false, meaning: "right event polarity (0 = OFF, 1 = ON)",
         compression: {filter: blosc2_zstd_5, chunks: [500000], shuffle: bit}}
      ev/right/ms_to_idx: {dtype: uint64, shape: ["*"], unit: "", required: false, meaning: "index of the first right event with t >= k ms (length floor(t_last / 1000) + 1)"}
      ev/right/intrinsics: {dtype: float64, shape: [3, 3], unit: px, required: false, meaning: "right event camera matrix K"}
      ev/right/dist_coeffs: {dtype: float64, shape: [4], unit: "", required: false, meaning: "right event radtan distortion [k1, k2, p1, p2]"}
      ev/right/resolution: {dtype: int32, shape: [2], unit: px, required: false, meaning: "right event sensor [width, height] (640, 480)"}
    attrs: {}

  rgb_left_rect_depth.h5:  # section 4.6 (<bag>_gt.h5); one entry per LiDAR scan, depth at the scan time
    required: false
    datasets:
      depth_cm:
        {dtype: uint16, shape: [N, H, W], unit: cm, required: true, meaning: "depth in the rectified left RGB image, 0 = none (H x W = 1456 x 1920 on the rig)",
         compression: {filter: blosc2_zstd_5, chunks: [1, H, W], shuffle: bit}}
      K_rect: {dtype: float64, shape: [3, 3], unit: px, required: true, meaning: "rectified left camera matrix"}
      R3: {dtype: float64, shape: [3, 3], unit: "", required: true, meaning: "rectl_R_rawl: raw left camera -> rectified left camera rotation"}
      imgl_T_ouster: {dtype: float64, shape: [4, 4], unit: m, required: true, meaning: "lidar -> raw left RGB camera"}
      raw_res: {dtype: int32, shape: [2], unit: px, required: true, meaning: "raw left image [width, height]"}
      poses:
        {dtype: float32, shape: [N, 4, 4], unit: m, required: true, meaning: "map_T_lidar from ouster/odom (LIO, not fused)",
         compression: {filter: blosc2}}  # section 4.6 names Blosc2 without codec, level or chunks
      timestamps: {dtype: float64, shape: [N], unit: s, required: true, meaning: "scan time (= ouster/t, end of scan)"}
      lidar_indices: {dtype: int64, shape: [N], unit: "", required: true, meaning: "index into ouster/t"}
      left_img_indices: {dtype: int64, shape: [N], unit: "", required: true, meaning: "index of the nearest img/left/t frame"}
    attrs:
      /:
        depth_scale_cm: {kind: number, required: true, meaning: "depth_cm units per metre (100.0)"}
        n_scans: {kind: number, required: true, meaning: "number of scans N"}

  flow.h5:  # section 4.7 (derive_flow.py); the reference does not release it ("derived, not stored")
    required: false
    datasets:
      flow_uv:
        {dtype: int16, shape: [N, 2, H, W], unit: 1/8 px, required: true, meaning: "forward ego-motion flow (u, v) to scan r + flow_gap in the rectified left image; -32768 = invalid",
         compression: {filter: blosc2_zstd_5, chunks: [1, 2, H, W], shuffle: bit}}
    attrs:
      /:
        flow_gap: {kind: number, required: true, meaning: "scans between the two frames of a flow (default 2, about 0.2 s)"}
        flow_scale: {kind: number, required: true, meaning: "stored value per pixel of flow (8)"}
        flow_invalid: {kind: number, required: true, meaning: "value of both channels where flow is invalid (-32768)"}
        n_scans: {kind: number, required: true, meaning: "number of scans N"}

# Datasets our pipeline adds that the reference does not have. Never required; validated where present
# (validate_file(..., include_ours=True)). Symbols share the group scope of the files above (ouster/column_t's N
# is ouster/t's N).
ours:
  data.h5:
    ouster/column_t: {dtype: float64, shape: [N, W], unit: s, required: false, meaning: "per-column main-clock time of each scan"}
    octo/trajectory/t: {dtype: float64, shape: [N], unit: s, required: false, meaning: "our odometry pose time"}
    octo/trajectory/world_T_body: {dtype: float64, shape: [N, 4, 4], unit: m, required: false, meaning: "body -> world pose of our odometry"}
    octo/clock_qa: {dtype: string, shape: [], unit: "", required: false, meaning: "clock-sync QA per sensor (JSON text)"}
