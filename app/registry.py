"""The registry: every stage of the pipeline, in DAG order. Adding a stage is one package plus one entry here.

The `octo` sub-commands (`app.cli`), `octo batch`'s choices (`app.batch`) and the dvc.yaml drift check
(`pipeline.dvc_check`, run by the tests) are derived from `STAGES`. The report stage is built last from the
outputs of all the others, so that a new stage's manifest and figures appear on the page without more code.
"""

from __future__ import annotations

from pipeline.stage_contract import Stage
from stages.clock_sync import STAGE as CLOCK_SYNC
from stages.decode import STAGE as DECODE
from stages.embed import STAGE as EMBED
from stages.events import STAGE as EVENTS
from stages.export import STAGE as EXPORT
from stages.ground_truth import STAGE as GROUND_TRUTH
from stages.odometry import STAGE as ODOMETRY
from stages.report import report_stage
from stages.simulate import STAGE as SIMULATE
from stages.tokens import STAGE as TOKENS
from stages.train_mae import STAGE as TRAIN_MAE
from stages.train_tokenizer import STAGE as TRAIN_TOKENIZER
from stages.windows import STAGE as WINDOWS

_PRODUCERS: tuple[Stage, ...] = (SIMULATE, DECODE, CLOCK_SYNC, ODOMETRY, GROUND_TRUTH, EVENTS, WINDOWS, EXPORT)
REPORT = report_stage(tuple(dict.fromkeys(s.output for s in _PRODUCERS)))

STAGES: dict[str, Stage] = {s.name: s for s in (*_PRODUCERS, REPORT, TRAIN_TOKENIZER, TOKENS, TRAIN_MAE, EMBED)}


def per_sequence_stages() -> list[Stage]:
    """The stages that run once per sequence of params.yaml `sequences` (what `octo batch` can fan out)."""
    return [s for s in STAGES.values() if s.foreach == "sequences"]
