"""The tokenizer training stage: one FSQ tokenizer per modality (RGB, events, LiDAR, IMU) trained on the windows
of every sequence listed in its params, scored on the held-out splits against trivial baselines.

Light on purpose (the CLI imports every stage declaration): the stage itself is `stages.train_tokenizer.stage`.
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.train_tokenizer.params import TrainTokenizerParams

STAGE = Stage(
    name="train_tokenizer",
    summary="Train one modality's FSQ tokenizer on the windows of the params' sequences; score it on held-out "
    "windows against the mean-frame and previous-frame baselines.",
    params_type=TrainTokenizerParams,
    inputs=(StageInput("data", "the data folder holding <sequence>/windows for each of the params' sequences",
                       "windows"),),
    output="tokenizers",
    run=lazy_run("stages.train_tokenizer.stage"),
    foreach="modalities",
    code_deps=("models", "stages/windows"),
)
