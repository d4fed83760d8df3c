"""The report stage: one self-contained HTML page per sequence, rendered from every stage output's manifest.

`report_stage(sources)` declares the stage; the composition root passes the outputs of every other
per-sequence stage (`raw`, `decoded`, `synced`, ...) as `sources`, so a new stage shows up in the report without
a change here. The page is written to `<sequence>/report/report.html` (see `stages.report.stage`).
"""

from __future__ import annotations

from pipeline.stage_contract import Stage, StageInput, lazy_run
from stages.report.params import ReportParams

__all__ = ["PAGE_NAME", "ReportParams", "report_stage"]

PAGE_NAME = "report.html"


def report_stage(sources: tuple[str, ...]) -> Stage:
    """The report stage reading the sequence sub-directories `sources` (each optional), in page order."""
    return Stage(
        name="report",
        summary="Render one self-contained HTML page from the manifests and QA figures of every stage that has "
        "run on a sequence.",
        params_type=ReportParams,
        inputs=tuple(StageInput(s, f"the {s} output", s, required=False) for s in sources),
        output="report",
        run=lazy_run("stages.report.stage"),
    )
