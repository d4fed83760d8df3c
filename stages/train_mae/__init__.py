"""The MAE pretraining stage: one masked autoencoder per variant (late fusion, early fusion, RGB-only image and
video MAEs) trained on the windows of the params' sequences against their frozen token targets, scored on held-out
windows against the median code and the previous time step.

Light on purpose (the CLI imports every stage declaration): the stage itself is `stages.train_mae.stage`.
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.train_mae.params import TrainMaeParams

STAGE = Stage(
    name="train_mae",
    summary="Pretrain one masked autoencoder variant on the params' sequences' windows and token targets; score "
    "masked-token L1 on held-out windows against the median code and the previous time step.",
    params_type=TrainMaeParams,
    inputs=(
        StageInput("data", "the data folder holding <sequence>/windows for each of the params' sequences", "windows"),
        StageInput("tokens", "the data folder holding <sequence>/tokens (the token targets) for the same sequences",
                   "tokens"),
    ),
    output="mae",
    run=lazy_run("stages.train_mae.stage"),
    foreach="variants",
    code_deps=("models", "stages/windows", "stages/tokens", "stages/train_tokenizer"),
)
