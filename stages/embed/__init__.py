"""The embedding stage: a sequence streamed step by step (every 0.2 s) through a trained MAE encoder, the
representation of every step a downstream user (a planner, a probe) reads, with the per-step latency.

Light on purpose (the CLI imports every stage declaration): the stage itself is `stages.embed.stage`, readers use
`stages.embed.api`.
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.embed.params import EmbedParams

STAGE = Stage(
    name="embed",
    summary="Stream a sequence step by step (0.2 s) through a trained MAE encoder (late fusion with its spatial "
    "cache): the representation of every step, and its latency.",
    params_type=EmbedParams,
    inputs=(
        StageInput("windows", "the windows output of the sequence (the windows params the steps are made with)",
                   "windows"),
        StageInput("odometry", "the odometry output (deskewed scans)", "odometry"),
        StageInput("synced", "the clock_sync output (frame times, IMU on the main clock)", "synced"),
        StageInput("decoded", "the decode stage's output (the RGB video)", "decoded"),
        StageInput("events", "the events stage's output (filter-bank readouts)", "events"),
        StageInput("rig", "rig bundle directory (sensors, calibrations, body_T_sensor)", "raw", "rig"),
        StageInput("checkpoint", "a train_mae output (data/mae/<variant>) or its model/mae.pt", "mae", "late",
                   shared=True),
    ),
    output="embeddings",
    run=lazy_run("stages.embed.stage"),
    code_deps=("models", "stages/windows", "stages/train_mae", "stages/train_tokenizer", "stages/odometry",
               "stages/clock_sync", "stages/decode", "stages/events"),
)
