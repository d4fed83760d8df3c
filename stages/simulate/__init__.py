"""The simulate stage: a synthetic rig recording (ROS 2 MCAP bag), its rig bundle and its truth.

Light on purpose (the CLI imports every stage declaration): the simulator itself is `stages.simulate.run`.
"""

from pipeline.stage_contract import Stage, lazy_run
from stages.simulate.params import SimulateParams

STAGE = Stage(
    name="simulate",
    summary="Simulate a rig recording: OUT/bag (ROS 2 MCAP), OUT/rig (rig bundle), OUT/truth (ground truth).",
    params_type=SimulateParams,
    inputs=(),
    output="raw",
    run=lazy_run("stages.simulate.run"),
    foreach="simulate",
)
