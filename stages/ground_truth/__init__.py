"""The ground-truth stage: depth and ego-motion flow for the left RGB camera and every event camera, at each
sample frame's mid-exposure time, from accumulated deskewed LiDAR scans; scored against truth when it exists.

Light on purpose (the CLI imports every stage declaration): the stage itself is `stages.ground_truth.stage`, and
other stages read its output through `stages.ground_truth.api` only.
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.ground_truth.params import GroundTruthParams

STAGE = Stage(
    name="ground_truth",
    summary="Depth and ego-motion flow for the RGB and event cameras from accumulated LiDAR (occlusion-aware).",
    params_type=GroundTruthParams,
    inputs=(
        StageInput("odometry", "the odometry output (deskewed scans, trajectory)", "odometry"),
        StageInput("synced", "the clock_sync output (frame mid-exposure times, LiDAR column times)", "synced"),
        StageInput("decoded", "the decode stage's output (the Ouster metadata: beam directions)", "decoded"),
        StageInput("rig", "rig bundle directory (camera calibrations, body_T_sensor)", "raw", "rig"),
        StageInput("truth", "simulator truth (accuracy in the report)", "raw", "truth", required=False),
    ),
    output="ground_truth",
    run=lazy_run("stages.ground_truth.stage"),
    code_deps=("stages/odometry", "stages/clock_sync", "stages/decode", "stages/simulate"),
)
