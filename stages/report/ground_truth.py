"""The ground-truth output's accuracy, its labelling methods side by side (ours, the reference's).

Read from the manifest's `qa.accuracy` (`stages.ground_truth.evaluate`, flattened): `<camera>/<method>/<metric>`
(fractions, px, counts) and `dynamic_points/<metric>`. One table per camera, rows = metrics, columns = methods
(ours, reference, then any other), the better value of a row in bold; then the dynamic-point labels' table. Flow
metrics carry their gap in the key (`flow_gap20_epe_median`: over 20 frames; `flow_gap2scans_...`: over 2 LiDAR
scans): each method's stored gap (params `flow_gap_frames`, `reference_flow_gap_scans`) shares one row group,
any other gap (ours at one frame) has its own. The report imports no other stage's code: the stage name and the
metric names are written here.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any, Literal

from stages.report.html import Html, join, table, tag

STAGE = "ground_truth"
METHOD_ORDER = ("ours", "reference")
DYNAMIC = "dynamic_points"

Unit = Literal["pct", "px", "count"]
# (metric, label, unit, better: -1 lower, +1 higher, 0 neither)
Row = tuple[str, str, Unit, int]
DEPTH_ROWS: tuple[Row, ...] = (
    ("depth_median_abs_rel", "depth: median |z - z*| / z*", "pct", -1),
    ("depth_mean_abs_rel", "depth: mean |z - z*| / z*", "pct", -1),
    ("depth_outlier_rate", "depth: outliers (error > 5 %)", "pct", -1),
    ("dynamic_pixel_outlier_rate", "depth: outliers on moving objects", "pct", -1),
    ("coverage", "coverage (pixels with depth)", "pct", 1),
    ("coverage_lower_half", "coverage, lower half of the image", "pct", 1),
    ("depth_pixels", "depth: pixels scored", "count", 0),
    ("frames", "frames scored", "count", 0),
)
FLOW_ROWS: tuple[Row, ...] = (
    ("epe_median", "end-point error, median", "px", -1),
    ("epe_mean", "end-point error, mean", "px", -1),
    ("outlier_1px", "share with error > 1 px", "pct", -1),
    ("outlier_3px", "share with error > 3 px", "pct", -1),
    ("pixels", "pixels scored", "count", 0),
)
DYNAMIC_ROWS: tuple[Row, ...] = (
    ("dynamic_removed_rate", "truly dynamic points removed (DA)", "pct", 1),
    ("static_kept_rate", "truly static points kept (SA)", "pct", 1),
    ("dynamic_points", "truly dynamic points", "count", 0),
    ("static_points", "truly static points", "count", 0),
    ("scans", "scans scored", "count", 0),
)
FLOW_KEY = re.compile(r"^(flow_gap(\d+)(scans)?)_(" + "|".join(m for m, *_ in FLOW_ROWS) + ")$")
STORED = "stored"


def format_metric(value: float | None, unit: Unit) -> str:
    """A metric as text: fractions as percentages (3 significant digits), px, counts with separators; None: —."""
    if value is None or not math.isfinite(value):
        return "—" if value is None else str(value)
    if unit == "count":
        return f"{round(value):,}"
    if unit == "px":
        return f"{value:.3g} px"
    pct = 100.0 * value
    if pct == 0:
        return "0 %"
    return "< 0.001 %" if abs(pct) < 1e-3 else f"{pct:.3g} %"


def _gap_text(prefix: str) -> str:
    match = FLOW_KEY.match(f"{prefix}_pixels")
    if match is None:
        return prefix
    n = int(match.group(2))
    unit = "LiDAR scan" if match.group(3) else "frame"
    return f"{n} {unit}{'s' if n != 1 else ''}"


def split_accuracy(accuracy: Mapping[str, Any]) -> tuple[dict[str, dict[str, dict[str, float]]], dict[str, float]]:
    """({camera: {method: {metric: value}}}, {dynamic metric: value}) of flat `qa.accuracy`; other keys ignored."""
    cameras: dict[str, dict[str, dict[str, float]]] = {}
    dynamic: dict[str, float] = {}
    for key, value in accuracy.items():
        if not isinstance(value, int | float) or isinstance(value, bool):
            continue
        parts = str(key).split("/")
        if len(parts) == 2 and parts[0] == DYNAMIC:
            dynamic[parts[1]] = float(value)
        elif len(parts) == 3:
            cameras.setdefault(parts[0], {}).setdefault(parts[1], {})[parts[2]] = float(value)
    return cameras, dynamic


def _methods(by_method: Mapping[str, Any]) -> list[str]:
    return [m for m in METHOD_ORDER if m in by_method] + sorted(m for m in by_method if m not in METHOD_ORDER)


def _cells(values: list[float | None], unit: Unit, better: int) -> list[Any]:
    """The row's cells, the best value bold when the methods differ."""
    known = [v for v in values if v is not None and math.isfinite(v)]
    best = None
    if better and len(known) > 1 and min(known) != max(known):
        best = min(known) if better < 0 else max(known)
    return [tag("strong", format_metric(v, unit)) if v is not None and v == best else format_metric(v, unit)
            for v in values]


def _stored_gaps(params: Mapping[str, Any]) -> dict[str, str]:
    """Method -> the flow prefix of the gap its stored labels use (from the manifest's params)."""
    out: dict[str, str] = {}
    if isinstance(params.get("flow_gap_frames"), int):
        out["ours"] = f"flow_gap{params['flow_gap_frames']}"
    if isinstance(params.get("reference_flow_gap_scans"), int):
        out["reference"] = f"flow_gap{params['reference_flow_gap_scans']}scans"
    return out


def camera_table(by_method: Mapping[str, Mapping[str, float]], params: Mapping[str, Any]) -> Html:
    """One camera's table: depth rows, then one group of flow rows per gap (module docstring)."""
    methods = _methods(by_method)
    rows: list[list[Any]] = []
    for metric, label, unit, better in DEPTH_ROWS:
        values = [by_method[m].get(metric) for m in methods]
        if any(v is not None for v in values):
            rows.append([label, *_cells(values, unit, better)])
    stored = _stored_gaps(params)
    groups: dict[str, dict[str, str]] = {}  # group -> method -> flow prefix
    for m in methods:
        for key in by_method[m]:
            if (match := FLOW_KEY.match(key)) is not None:
                prefix = match.group(1)
                groups.setdefault(STORED if stored.get(m) == prefix else prefix, {})[m] = prefix
    for group in sorted(groups, key=lambda g: (g != STORED, g)):
        prefixes = groups[group]
        gaps = ", ".join(f"{m}: {_gap_text(p)}" for m, p in prefixes.items())
        title = f"flow at the stored labels' gap ({gaps})" if group == STORED else f"flow over {_gap_text(group)}"
        rows.append([tag("strong", title), *([""] * len(methods))])
        for metric, label, unit, better in FLOW_ROWS:
            values = [by_method[m].get(f"{prefixes[m]}_{metric}") if m in prefixes else None for m in methods]
            rows.append([label, *_cells(values, unit, better)])
    return table(["metric", *methods], rows, cls="methods", num_cols=set(range(1, len(methods) + 1)))


def comparison(accuracy: Mapping[str, Any], params: Mapping[str, Any]) -> Html:
    """The side-by-side tables of a ground_truth output's accuracy (empty when it has no per-camera metrics)."""
    cameras, dynamic = split_accuracy(accuracy)
    parts: list[Html] = []
    for camera, by_method in cameras.items():
        parts.append(tag("h4", join(["camera ", tag("code", camera)])))
        parts.append(camera_table(by_method, params))
    if dynamic:
        parts.append(tag("h4", "dynamic points (LiDAR points labelled moving by free-space carving)"))
        rows = [[label, format_metric(dynamic[metric], unit)] for metric, label, unit, _ in DYNAMIC_ROWS
                if metric in dynamic]
        parts.append(table(["metric", "value"], rows, num_cols={1}))
    return join(parts)
