"""The report's ground-truth section: ours and the reference side by side, from a fabricated manifest."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import pytest

from pipeline.shards import ShardWriter
from stages.report.ground_truth import format_metric, split_accuracy
from tests.stages.report.sequence import make_png

RenderPage = Callable[..., str]

METHODS = {
    "ours": {"depth_median_abs_rel": 0.0020568, "depth_mean_abs_rel": 0.005221, "depth_outlier_rate": 0.0038076,
             "coverage": 0.4958, "coverage_lower_half": 0.5555, "dynamic_pixel_outlier_rate": 0.1485,
             "depth_pixels": 10168020.0, "frames": 119.0,
             "flow_gap1_epe_median": 0.01511, "flow_gap1_epe_mean": 0.026, "flow_gap1_outlier_1px": 7.24e-05,
             "flow_gap1_outlier_3px": 1.18e-06, "flow_gap1_pixels": 10167367.0,
             "flow_gap20_epe_median": 0.1382, "flow_gap20_epe_mean": 0.7571, "flow_gap20_outlier_1px": 0.1368,
             "flow_gap20_outlier_3px": 0.04954, "flow_gap20_pixels": 10167367.0},
    "reference": {"depth_median_abs_rel": 0.0043878, "depth_mean_abs_rel": 0.03833, "depth_outlier_rate": 0.04689,
                  "coverage": 0.4244, "coverage_lower_half": 0.4425, "dynamic_pixel_outlier_rate": 0.6772,
                  "depth_pixels": 8690579.0, "frames": 119.0,
                  "flow_gap2scans_epe_median": 0.1303, "flow_gap2scans_epe_mean": 1.0642,
                  "flow_gap2scans_outlier_1px": 0.1159, "flow_gap2scans_outlier_3px": 0.04689,
                  "flow_gap2scans_pixels": 8631026.0},
}
DYNAMIC = {"dynamic_removed_rate": 0.96311, "static_kept_rate": 0.99605, "dynamic_points": 38357.0,
           "static_points": 7495064.0, "scans": 150.0}
FIGURE = "ground truth: cam0 frame 317: depth, flow, errors vs truth"


def _accuracy() -> dict[str, float]:
    flat = {f"{cam}/{m}/{k}": v for cam in ("cam0", "event_camera_0") for m, vals in METHODS.items()
            for k, v in vals.items()}
    return flat | {f"dynamic_points/{k}": v for k, v in DYNAMIC.items()}


def _write_ground_truth(seq: Path) -> None:
    """A ground_truth output as the stage writes it with truth and figures (no stage run)."""
    params = {"method": "ours", "flow_gap_frames": 20, "reference_flow_gap_scans": 2, "figure": True}
    with ShardWriter(seq / "ground_truth", "ground_truth", params) as w:
        make_png(w.add_file("qa", "cam0_frame000317.png"), "cam0")
        (w.path / "ground_truth_report.json").write_text("{}")
        w.qa["report"] = "ground_truth_report.json"
        w.qa["accuracy"] = _accuracy()
        w.qa["figures"] = {FIGURE: "qa/cam0_frame000317.png"}


def _section(page: str, name: str) -> str:
    match = re.search(rf'<section class="output" id="output-{name}">(.*?)</section>', page, re.S)
    assert match, f"no section for {name}"
    return match.group(1)


def _row(html: str, label: str) -> list[str]:
    """The cells after the label cell of the first row labelled `label`, tags stripped."""
    match = re.search(rf"<tr><td>{re.escape(label)}</td>(.*?)</tr>", html)
    assert match, f"no row {label!r}"
    return [re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", match.group(1))]


def _camera_table(section: str, camera: str) -> str:
    return section.split(f"camera <code>{camera}</code></h4>", 1)[1].split("</table>", 1)[0]


def test_methods_side_by_side(sequence: Path, render_page: RenderPage) -> None:
    _write_ground_truth(sequence)
    section = _section(render_page(sequence), "ground_truth")
    cam0 = _camera_table(section, "cam0")
    assert "<th>metric</th><th class=\"num\">ours</th><th class=\"num\">reference</th>" in cam0
    assert _row(cam0, "depth: median |z - z*| / z*") == ["0.206 %", "0.439 %"]
    assert "<strong>0.206 %</strong>" in cam0  # lower error is better
    assert "<strong>49.6 %</strong>" in cam0  # higher coverage is better
    assert _row(cam0, "depth: pixels scored") == ["10,168,020", "8,690,579"]
    assert "<strong>10,168,020</strong>" not in cam0  # counts are not ranked
    # both methods' stored gaps share a group; ours at one frame has its own, without a reference value
    stored = cam0.split("flow at the stored labels&#x27; gap (ours: 20 frames, reference: 2 LiDAR scans)", 1)[1]
    assert _row(stored, "end-point error, median") == ["0.138 px", "0.13 px"]
    assert _row(stored, "share with error &gt; 1 px") == ["13.7 %", "11.6 %"]
    one = cam0.split("flow over 1 frame", 1)[1]
    assert _row(one, "end-point error, median") == ["0.0151 px", "—"]
    assert _row(one, "share with error &gt; 1 px") == ["0.00724 %", "—"]
    assert _row(one, "share with error &gt; 3 px") == ["&lt; 0.001 %", "—"]
    assert "camera <code>event_camera_0</code>" in section
    dynamic = section.split("dynamic points (", 1)[1]
    assert _row(dynamic, "truly dynamic points removed (DA)") == ["96.3 %"]
    assert _row(dynamic, "truly static points kept (SA)") == ["99.6 %"]
    assert f"all {len(_accuracy())} metrics" in section  # the flat list stays, collapsed


def test_figures_listed(sequence: Path, render_page: RenderPage) -> None:
    _write_ground_truth(sequence)
    section = _section(render_page(sequence), "ground_truth")
    assert section.count('<img src="data:image/png;base64,') == 1
    assert f"{FIGURE} (qa/cam0_frame000317.png)" in section


def test_other_stages_keep_the_flat_table(sequence: Path, render_page: RenderPage) -> None:
    with ShardWriter(sequence / "odometry", "odometry", {}) as w:
        w.qa["accuracy"] = {"cam0/ours/coverage": 0.5}
    section = _section(render_page(sequence), "odometry")
    assert "<h4>" not in section and "cam0/ours/coverage" in section


def test_report_reads_ground_truth() -> None:
    from app.registry import REPORT

    assert "ground_truth" in [i.name for i in REPORT.inputs]


def test_split_accuracy_ignores_other_keys() -> None:
    cams, dyn = split_accuracy({"a/b/c": 1, "dynamic_points/scans": 3, "x": 2, "a/b/flag": True, "a/b/s": "t"})
    assert cams == {"a": {"b": {"c": 1.0}}} and dyn == {"scans": 3.0}


@pytest.mark.parametrize(("value", "unit", "text"), [
    (0.0020568, "pct", "0.206 %"), (0.0, "pct", "0 %"), (1e-8, "pct", "< 0.001 %"), (1.0, "pct", "100 %"),
    (0.13818, "px", "0.138 px"), (12.0, "px", "12 px"), (38357.0, "count", "38,357"), (None, "pct", "—"),
    (float("nan"), "px", "nan"),
])
def test_format_metric(value: float | None, unit: str, text: str) -> None:
    assert format_metric(value, unit) == text  # type: ignore[arg-type]
