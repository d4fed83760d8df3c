"""The parts of the page: the header with its table of contents, and one section per stage output.

Everything is rendered generically from the manifest schema (`pipeline.shards.ShardWriter._commit`): stage,
code version, params, inputs with hashes, streams with rows and counts, warnings, `qa.input_damage`,
`qa.accuracy`, the remaining `qa` values, and the figures and videos the manifest lists. No stage-specific code:
a new stage's output shows up as soon as it writes a manifest. One addition: a ground_truth output's accuracy
is also shown as its labelling methods side by side (`stages.report.ground_truth`), the full list collapsed.
"""

from __future__ import annotations

import os
import urllib.parse
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stages.report import ground_truth
from stages.report.collect import BROWSER_CODECS, Media, OutputView, as_mapping, media_of, video_codec
from stages.report.html import Html, data_uri, details, esc, format_value, join, table, tag

# qa keys that get a section of their own; every other qa entry is listed under "QA values".
QA_OWN_SECTIONS = ("accuracy", "figures", "input_damage")
STATUS_TEXT = {"complete": "complete", "incomplete": "incomplete", "not-run": "not run"}
# A "QA values" table with at most this many rows is shown expanded.
OPEN_QA_ROWS = 40


@dataclass(frozen=True)
class RenderContext:
    """What a section needs besides the manifest.

    embed_max_bytes: media larger than this are linked, not embedded.
    page_dir: the directory the page ends up in (links to large media are relative to it).
    """

    embed_max_bytes: int
    page_dir: Path


def anchor(name: str) -> str:
    """The element id of an output's section."""
    return "output-" + "".join(c if c.isalnum() or c in "-_" else "-" for c in name)


def flatten(value: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """(dotted key, leaf) pairs of a nested mapping; lists and scalars are leaves, `{}` is a leaf too."""
    if isinstance(value, Mapping) and value:
        rows: list[tuple[str, Any]] = []
        for key, item in value.items():
            rows.extend(flatten(item, f"{prefix}.{key}" if prefix else str(key)))
        return rows
    return [(prefix, value)]


def none(text: str) -> Html:
    """A muted placeholder (``none``, ``no truth``...)."""
    return tag("p", text, cls="none")


def kv_table(value: Mapping[str, Any], key_header: str = "key", value_header: str = "value") -> Html:
    """A nested mapping as a two-column table of dotted keys and values."""
    rows = flatten(value)
    num = {1} if all(isinstance(v, int | float) for _, v in rows) else set()
    return table([key_header, value_header], ([k, tag("span", v, cls="mono")] for k, v in rows), num_cols=num)


def render_value(value: Any) -> Html:
    """Any JSON value: a mapping as a key/value table, a list of mappings as a table, a list as items."""
    if isinstance(value, Mapping):
        return kv_table(value) if value else none("none")
    if isinstance(value, list | tuple):
        if not value:
            return none("none")
        if all(isinstance(v, Mapping) for v in value):
            columns = list(dict.fromkeys(k for v in value for k in v))
            return table(columns, ([v.get(c, "") for c in columns] for v in value))
        return tag("ul", join(tag("li", v) for v in value))
    return tag("p", value, cls="mono")


def _counts(counts: Any) -> Html:
    if not isinstance(counts, Mapping) or not counts:
        return Html("")
    return join(tag("div", f"{k}: {format_value(v)}", cls="mono") for k, v in counts.items())


def streams_table(streams: Any) -> Html:
    """Stream | kind | files | rows | counts | info (collapsed)."""
    if not isinstance(streams, Mapping) or not streams:
        return none("no streams")
    rows = []
    for name, rec in streams.items():
        rec = rec if isinstance(rec, Mapping) else {}
        files = rec.get("files")
        info = rec.get("info")
        rows.append([
            tag("code", name),
            rec.get("kind", ""),
            len(files) if isinstance(files, list) else "",
            f"{n_rows:,}" if isinstance(n_rows := rec.get("rows"), int) else "",
            _counts(rec.get("counts")),
            details("info", kv_table(info)) if isinstance(info, Mapping) and info else "",
        ])
    return table(["stream", "kind", "files", "rows", "counts", "info"], rows, cls="streams", num_cols={2, 3})


def _link(path: Path, ctx: RenderContext) -> str:
    relative = os.path.relpath(os.path.abspath(path), os.path.abspath(ctx.page_dir))
    return urllib.parse.quote(Path(relative).as_posix())


def media_block(media: Media, ctx: RenderContext) -> Html:
    """One figure (embedded image), video (embedded, with a link to the file) or a link when it is too large."""
    caption = media.label if media.label == media.relpath else f"{media.label} ({media.relpath})"
    if media.problem is not None:
        return tag("p", f"{caption}: {media.problem}", cls="problem")
    size = media.path.stat().st_size
    link = tag("a", media.relpath, href=_link(media.path, ctx))
    why = None
    if media.kind == "file":
        why = ""
    elif size > ctx.embed_max_bytes:
        why = f", over the {ctx.embed_max_bytes / (1 << 20):g} MiB embed limit"
    elif media.kind == "video" and (codec := video_codec(media.path)) not in BROWSER_CODECS:
        why = (f", {codec} video: browsers do not play it, open it with a video player" if codec
               else ", not a readable video")
    if why is not None:
        return tag("p", join([f"{media.label}: ", link, f" ({size / (1 << 20):.1f} MiB{why})"]), cls="media-link")
    uri = data_uri(media.path.read_bytes(), media.mime)
    if media.kind == "image":
        body = Html(f'<img src="{esc(uri)}" alt="{esc(media.label)}">')
        return tag("figure", join([body, tag("figcaption", caption)]))
    body = Html(f'<video controls preload="metadata" src="{esc(uri)}"></video>')
    return tag("figure", join([body, tag("figcaption", join([f"{media.label}: ", link]))]))


def _heading(text: str) -> Html:
    return tag("h3", text)


def output_section(view: OutputView, ctx: RenderContext) -> Html:
    """The section of one stage output; for an incomplete or missing one, only the reason."""
    header = [tag("h2", view.name), tag("span", STATUS_TEXT[view.status], cls=f"status {view.status}")]
    manifest = view.manifest
    if manifest is None:
        parts: list[Html] = [tag("header", join(header)), tag("p", view.problem or "", cls="problem")]
        return tag("section", join(parts), cls="output", id=anchor(view.name))
    header.append(tag("span", join(["stage ", tag("code", manifest.get("stage", ""))])))
    header.append(tag("span", join(["code ", tag("code", manifest.get("code_version", "unknown"))])))
    qa = as_mapping(manifest.get("qa"))
    params = manifest.get("params")
    inputs = manifest.get("inputs")
    warnings = manifest.get("warnings")
    parts = [tag("header", join(header))]

    parts.append(_heading("Params"))
    parts.append(tag("p", join(["params hash ", tag("code", manifest.get("params_hash", ""))]), cls="sub"))
    parts.append(kv_table(params, "param") if isinstance(params, Mapping) and params else none("no params"))

    parts.append(_heading("Inputs"))
    if isinstance(inputs, Mapping) and inputs:
        parts.append(table(["input", "sha256"], ([k, tag("code", v)] for k, v in inputs.items())))
    else:
        parts.append(none("no inputs"))

    parts.append(_heading("Streams"))
    parts.append(streams_table(manifest.get("streams")))

    parts.append(_heading("Warnings"))
    if isinstance(warnings, list) and warnings:
        parts.append(tag("ul", join(tag("li", w) for w in warnings), cls="warnings"))
    else:
        parts.append(none("none"))

    parts.append(_heading("Damage"))
    parts.append(render_value(qa["input_damage"]) if "input_damage" in qa else none("not reported by this stage"))

    parts.append(_heading("Accuracy against truth"))
    accuracy = qa.get("accuracy")
    if accuracy is None:
        parts.append(none("no truth"))
    elif isinstance(accuracy, Mapping) and accuracy:
        compared = Html("")
        if manifest.get("stage") == ground_truth.STAGE:
            compared = ground_truth.comparison(accuracy, as_mapping(params))
        if compared:
            parts.append(compared)
            parts.append(details(f"all {len(flatten(accuracy))} metrics", kv_table(accuracy, "metric", "value")))
        else:
            parts.append(kv_table(accuracy, "metric", "value"))
    else:
        parts.append(render_value(accuracy))

    rest = {k: v for k, v in qa.items() if k not in QA_OWN_SECTIONS}
    parts.append(_heading("QA values"))
    if rest:
        n_rows = len(flatten(rest))
        parts.append(details(f"{n_rows} values", kv_table(rest), is_open=n_rows <= OPEN_QA_ROWS))
    else:
        parts.append(none("none"))

    media = media_of(view)
    parts.append(_heading("Figures"))
    if media:
        parts.append(tag("div", join(media_block(m, ctx) for m in media), cls="figures"))
    else:
        parts.append(none("no figures"))
    return tag("section", join(parts), cls="output", id=anchor(view.name))


def page_header(title: str, sequence: str, views: Iterable[OutputView]) -> Html:
    """The title, the sequence name and a table of contents with each output's status."""
    views = list(views)
    complete = sum(v.status == "complete" for v in views)
    rows = []
    for v in views:
        qa = as_mapping(v.section("qa"))
        warnings = v.section("warnings")
        streams = v.section("streams")
        rows.append([
            tag("a", v.name, href=f"#{anchor(v.name)}"),
            STATUS_TEXT[v.status],
            v.section("stage") or "",
            len(streams) if isinstance(streams, Mapping) else "",
            len(warnings) if isinstance(warnings, list) else "",
            ("yes" if "accuracy" in qa else "no truth") if v.manifest is not None else "",
            len(media_of(v)) if v.manifest is not None else "",
        ])
    toc = table(["output", "status", "stage", "streams", "warnings", "accuracy", "figures"], rows,
                num_cols={3, 4, 6})
    sub = f"sequence {sequence} · {complete} of {len(views)} stage outputs complete"
    return tag("header", join([tag("h1", title), tag("p", sub, cls="sub"), tag("nav", toc)]))
