"""The release export: one sequence's products in the published OctoSense layout (`data.h5`, `events.h5`, the
left camera's depth and flow files, the videos, a `metadata.jsonl` record), the form the dataset's users read.

Light on purpose (the CLI imports every stage declaration): the stage itself is `stages.export.stage`.
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.export.params import ExportParams

STAGE = Stage(
    name="export",
    summary="Write one sequence in the released OctoSense layout (data.h5, events.h5, rgb_left_rect_depth.h5, "
    "flow.h5, img_<side>.mp4, metadata.jsonl), checked against schemas/release_schema.yaml.",
    params_type=ExportParams,
    inputs=(
        StageInput("decoded", "the decode stage's output (videos, LiDAR fields, events, metadata)", "decoded"),
        StageInput("synced", "the clock_sync output (every stream on the main clock)", "synced"),
        StageInput("odometry", "the odometry output (trajectory, deskewed scans)", "odometry"),
        StageInput("ground_truth", "the ground-truth output (left RGB depth and flow)", "ground_truth"),
        StageInput("rig", "rig bundle directory (sensors, calibrations, body_T_sensor)", "raw", "rig"),
    ),
    output="release",
    run=lazy_run("stages.export.stage"),
    code_deps=("stages/decode", "stages/clock_sync", "stages/odometry", "stages/ground_truth"),
)
