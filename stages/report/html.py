"""HTML building blocks of the report page: escaping, tables, data URIs and the page template.

Every piece of text that comes from a manifest or a path goes through `esc`. Fragments that are already HTML are
`Html` strings, which `esc` leaves alone, so a builder can take either text or HTML without double escaping.
The page carries its CSS inline and a Content-Security-Policy that allows only inline styles and `data:`
images and media: opening it never touches the network, and it needs no JavaScript.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Collection, Iterable, Sequence
from typing import Any

# Values longer than this (JSON of big lists, long messages) are cut, with a note of how much was left out.
MAX_VALUE_CHARS = 2000


class Html(str):
    """A string that is already HTML (safe to insert as is)."""

    __slots__ = ()


def esc(value: Any) -> Html:
    """`value` as HTML text: `Html` unchanged, anything else formatted (`format_value`) and escaped."""
    if isinstance(value, Html):
        return value
    return Html(html.escape(value if isinstance(value, str) else format_value(value), quote=True))


def join(parts: Iterable[Any], sep: str = "") -> Html:
    """Concatenate text and HTML fragments, escaping the text ones."""
    return Html(sep.join(esc(p) for p in parts))


def tag(name: str, body: Any = "", **attrs: Any) -> Html:
    """``<name attrs>body</name>``; attribute values are escaped, a `cls` attribute becomes ``class``."""
    rendered = "".join(
        f' {"class" if k == "cls" else k.replace("_", "-")}="{esc(v)}"' for k, v in attrs.items() if v is not None
    )
    return Html(f"<{name}{rendered}>{esc(body)}</{name}>")


def format_value(value: Any) -> str:
    """A short human-readable text of a manifest value (numbers to 6 significant digits, JSON otherwise)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        text = f"{value:.6g}"
        return text if any(c in text for c in ".e") else f"{text}.0"
    if isinstance(value, str):
        text = value
    else:
        text = json.dumps(value, sort_keys=True, separators=(", ", ": "), default=str)
    if len(text) > MAX_VALUE_CHARS:
        text = f"{text[:MAX_VALUE_CHARS]}… ({len(text) - MAX_VALUE_CHARS:,} more characters)"
    return text


def table(headers: Sequence[Any], rows: Iterable[Sequence[Any]], cls: str | None = None,
          num_cols: Collection[int] = ()) -> Html:
    """A table with a header row; cells are text (escaped) or `Html`; columns in `num_cols` align right."""

    def cells(row: Sequence[Any], cell: str) -> Html:
        return join(tag(cell, c, cls="num" if i in num_cols else None) for i, c in enumerate(row))

    head = tag("tr", cells(headers, "th"))
    body = join(tag("tr", cells(row, "td")) for row in rows)
    return tag("table", Html(f"<thead>{head}</thead><tbody>{body}</tbody>"), cls=cls)


def details(summary: Any, body: Any, is_open: bool = False) -> Html:
    """A collapsible block (``<details>``; works without JavaScript)."""
    return Html(f"<details{' open' if is_open else ''}><summary>{esc(summary)}</summary>{esc(body)}</details>")


def data_uri(data: bytes, mime: str) -> str:
    """``data:<mime>;base64,...`` of `data`."""
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


CSS = """
:root { --fg: #1d2329; --muted: #5d6b78; --line: #d5dbe1; --bg: #ffffff; --band: #f3f5f7;
        --ok: #1f7a3a; --bad: #a3261b; --warn: #8a5a00; }
* { box-sizing: border-box; }
body { margin: 0; padding: 1.5rem 2rem 3rem; font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif;
       color: var(--fg); background: var(--bg); }
h1 { font-size: 1.6rem; margin: 0 0 .25rem; }
h2 { font-size: 1.25rem; margin: 0; }
h3 { font-size: 1rem; margin: 1.2rem 0 .4rem; color: var(--muted); text-transform: uppercase;
     letter-spacing: .04em; }
h4 { font-size: .95rem; margin: .9rem 0 .2rem; }
.sub { color: var(--muted); margin: 0 0 1.2rem; }
section.output { border: 1px solid var(--line); border-radius: 6px; padding: 1rem 1.2rem; margin: 1.2rem 0; }
section.output > header { display: flex; gap: 1rem; align-items: baseline; flex-wrap: wrap; }
.status { font-weight: 600; padding: .05rem .5rem; border-radius: 4px; font-size: .85rem; }
.status.complete { color: var(--ok); background: #e4f3e8; }
.status.incomplete, .status.not-run { color: var(--bad); background: #f8e5e3; }
table { border-collapse: collapse; margin: .3rem 0; max-width: 100%; }
th, td { border: 1px solid var(--line); padding: .2rem .55rem; text-align: left; vertical-align: top; }
th { background: var(--band); font-weight: 600; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
td { overflow-wrap: anywhere; }
code, .mono { font-family: ui-monospace, "SFMono-Regular", Menlo, Consolas, monospace; font-size: .92em; }
ul.warnings li { color: var(--warn); }
.none { color: var(--muted); font-style: italic; }
.problem { color: var(--bad); }
details > summary { cursor: pointer; color: var(--muted); }
.figures { display: flex; flex-wrap: wrap; gap: 1rem; }
figure { margin: 0; max-width: 100%; }
figure img, figure video { max-width: min(100%, 960px); height: auto; border: 1px solid var(--line); }
figcaption { color: var(--muted); font-size: .9rem; }
nav table td:first-child a { font-weight: 600; }
"""

CSP = "default-src 'none'; img-src data:; media-src data:; style-src 'unsafe-inline'"


def page(title: str, header: Html, sections: Iterable[Html]) -> str:
    """The whole document: inline CSS, no scripts, no external resources."""
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<meta http-equiv="Content-Security-Policy" content="{esc(CSP)}">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{esc(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
        f"{header}\n{join(sections, chr(10))}\n</body>\n</html>\n"
    )
