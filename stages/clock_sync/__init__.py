"""The clock_sync stage: every sensor clock fitted to the main clock, and every decoded stream put on it.

Light on purpose (the CLI imports every stage declaration): the stage itself is `stages.clock_sync.stage`, and
other stages read its output through `stages.clock_sync.api` only.
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.clock_sync.config import ClockSyncParams

STAGE = Stage(
    name="clock_sync",
    summary="Fit every sensor clock to the main clock (coded PPS, Kalman + RTS) and put every stream on it.",
    params_type=ClockSyncParams,
    inputs=(
        StageInput("decoded", "the decode stage's output", "decoded"),
        StageInput("rig", "rig bundle directory", "raw", "rig"),
        StageInput("truth", "simulator truth (accuracy in the report)", "raw", "truth", required=False),
    ),
    output="synced",
    run=lazy_run("stages.clock_sync.stage"),
    code_deps=("stages/simulate",),  # reads the simulator's truth through stages.simulate.api (accuracy)
)
