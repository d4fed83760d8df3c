"""The windows stage: per sequence, the model's training samples: 1.4 s windows of 8 LiDAR scans, the left RGB
frames and event readouts paired with them, 1.6 s of IMU, the ego-motion targets; splits by time blocks.

Light on purpose (the CLI imports every stage declaration): the stage itself is `stages.windows.stage`, and
readers (training, probes) use `stages.windows.api` (a torch Dataset over the shards).
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.windows.params import WindowsParams

STAGE = Stage(
    name="windows",
    summary="Cut a sequence into 1.4 s training windows (LiDAR, RGB, events, IMU, ego-motion targets), split by "
    "time blocks.",
    params_type=WindowsParams,
    inputs=(
        StageInput("odometry", "the odometry output (deskewed scans, trajectory)", "odometry"),
        StageInput("synced", "the clock_sync output (frame times, IMU, CAN on the main clock)", "synced"),
        StageInput("decoded", "the decode stage's output (the RGB video)", "decoded"),
        StageInput("events", "the events stage's output (filter-bank readouts)", "events"),
        StageInput("ground_truth", "the ground-truth stage's output (which frames have labels)", "ground_truth"),
        StageInput("rig", "rig bundle directory (sensors, calibrations, body_T_sensor)", "raw", "rig"),
    ),
    output="windows",
    run=lazy_run("stages.windows.stage"),
    code_deps=("stages/odometry", "stages/clock_sync", "stages/decode", "stages/events", "stages/ground_truth"),
)
