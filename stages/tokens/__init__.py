"""The token-targets stage: per sequence, the frozen tokenizers applied once to every window (the MAE's targets),
so that MAE training never runs a tokenizer.

Light on purpose (the CLI imports every stage declaration): the stage itself is `stages.tokens.stage`, readers
use `stages.tokens.api`.
"""

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.tokens.params import TokensParams

STAGE = Stage(
    name="tokens",
    summary="Apply the frozen tokenizers to every window of a sequence: FSQ values and code indices per token, the "
    "masked autoencoder's targets.",
    params_type=TokensParams,
    inputs=(
        StageInput("windows", "the windows output of the sequence", "windows"),
        StageInput("tokenizers", "the tokenizers folder (<modality>/ for each modality, train_tokenizer's outputs)",
                   "tokenizers", shared=True),
    ),
    output="tokens",
    run=lazy_run("stages.tokens.stage"),
    code_deps=("models", "stages/windows", "stages/train_tokenizer"),
)
