"""Run the report stage: `<out>/report.html`, one self-contained page for a sequence.

The page is written through `pipeline.shards.ShardWriter`, so it appears atomically together with the
output's `_manifest.json` (stream ``""``, file ``report.html``: the page is at ``<out>/report.html``, which is
``data/<sequence>/report/report.html`` in the sequence layout). The manifest's inputs are the outputs that
were complete when the page was rendered; the others are shown on the page as "not run" or "incomplete".
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from pipeline.config import to_jsonable
from pipeline.shards import ShardWriter
from stages.report import PAGE_NAME
from stages.report.collect import OutputView, load_output, media_of
from stages.report.html import page
from stages.report.params import ReportParams
from stages.report.sections import RenderContext, output_section, page_header

# The page's stream in the manifest: "" puts the page at the top of the output directory.
PAGE_STREAM = ""


def sequence_name(inputs: Mapping[str, Path | None], out: Path) -> str:
    """The sequence: the name of the directory holding the inputs (else the one holding `out`)."""
    parents = [os.path.abspath(Path(p).parent) for p in inputs.values() if p is not None]
    base = os.path.commonpath(parents) if parents else os.path.abspath(out.parent)
    return Path(base).name or base


def render(params: ReportParams, views: list[OutputView], sequence: str, page_dir: Path) -> str:
    """The page's HTML for `views` (in page order)."""
    title = params.title or f"OctoSense report: {sequence}"
    ctx = RenderContext(params.embed_max_bytes, page_dir)
    return page(title, page_header(title, sequence, views), (output_section(v, ctx) for v in views))


def run(params: ReportParams, inputs: Mapping[str, Path | None], out: Path) -> int:
    """Render the report of the outputs `inputs` (name -> directory or None) into `out`; returns 0."""
    out = Path(out)
    views = [load_output(name, None if path is None else Path(path)) for name, path in inputs.items()]
    complete: dict[str, Path] = {}
    for v in views:
        if v.directory is not None and v.manifest is not None:
            complete[v.name] = v.directory
    html_text = render(params, views, sequence_name(inputs, out), out)
    with ShardWriter(out, "report", to_jsonable(params), inputs=complete) as shards:
        shards.add_file(PAGE_STREAM, PAGE_NAME, kind="html").write_text(html_text, encoding="utf-8")
        shards.set_info(PAGE_STREAM, bytes=len(html_text.encode("utf-8")),
                        figures=sum(len(media_of(v)) for v in views))
        shards.qa["outputs"] = {v.name: v.status for v in views}
        for v in views:
            if v.status == "incomplete":
                shards.warn(f"{v.name}: {v.problem}")
    return 0
