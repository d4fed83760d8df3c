"""The odometry stage: deskewed LiDAR scans and a body trajectory on the main clock (kiss-icp or rko-lio, then an
offline refinement), scored against truth when it exists.

Light on purpose (the CLI imports every stage declaration): the stage itself is `stages.odometry.stage`, and
other stages read its output through `stages.odometry.api` only.
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.odometry.params import OdometryParams

STAGE = Stage(
    name="odometry",
    summary="LiDAR odometry on the main clock (kiss-icp or rko-lio + offline refinement): poses, deskewed scans.",
    params_type=OdometryParams,
    inputs=(
        StageInput("decoded", "the decode stage's output (LiDAR ranges, Ouster metadata)", "decoded"),
        StageInput("synced", "the clock_sync output (LiDAR column times, IMU on the main clock)", "synced"),
        StageInput("rig", "rig bundle directory (body_T_sensor of the LiDAR and the IMU)", "raw", "rig"),
        StageInput("truth", "simulator truth (accuracy in the report)", "raw", "truth", required=False),
    ),
    output="odometry",
    run=lazy_run("stages.odometry.stage"),
    code_deps=("stages/decode", "stages/clock_sync", "stages/simulate"),
)
