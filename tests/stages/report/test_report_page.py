"""Unit tests of the report page: statuses, escaping, accuracy, media embedding and the atomic write."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import pytest

from pipeline.errors import ConfigError
from pipeline.shards import ShardWriter, open_shards
from stages.report import PAGE_NAME, report_stage
from stages.report.html import esc, format_value
from stages.report.params import ReportParams
from tests.stages.report.sequence import (
    DAMAGE_LOST,
    SECRET_FIGURE,
    SEQUENCE,
    SOURCES,
    WARNING_TEXT,
    make_png,
    sequence_inputs,
)

RenderPage = Callable[..., str]


def _section(page: str, name: str) -> str:
    """The HTML of output `name`'s section."""
    match = re.search(rf'<section class="output" id="output-{name}">(.*?)</section>', page, re.S)
    assert match, f"no section for {name}"
    return match.group(1)


def test_stage_declaration() -> None:
    stage = report_stage(SOURCES)
    assert stage.name == "report" and stage.output == "report"
    assert stage.sources == SOURCES
    assert all(not i.required for i in stage.inputs)
    assert isinstance(stage.default_params(), ReportParams)


def test_params_are_strict() -> None:
    stage = report_stage(("raw",))
    assert stage.params_from({"embed_max_mb": 1}, "t").embed_max_mb == 1.0
    with pytest.raises(ConfigError, match="unknown key 'nope'"):
        stage.params_from({"nope": 1}, "t")
    with pytest.raises(ConfigError, match="embed_max_mb"):
        ReportParams(embed_max_mb=-1.0)


def test_incomplete_and_missing_outputs(rendered: Path) -> None:
    page = rendered.read_text()
    assert "sequence drive_01 · 3 of 6 stage outputs complete" in page
    odometry = _section(page, "odometry")
    assert "incomplete" in odometry and "_manifest.json" in odometry
    assert SECRET_FIGURE not in page  # an incomplete output's files are never read
    assert "not valid JSON" in _section(page, "events")
    assert "not run" in _section(page, "ground_truth")
    manifest = open_shards(rendered.parent, "report").manifest
    assert manifest["qa"]["outputs"] == {"raw": "complete", "decoded": "complete", "synced": "complete",
                                         "odometry": "incomplete", "ground_truth": "not-run",
                                         "events": "incomplete"}
    assert sorted(manifest["inputs"]) == ["decoded", "raw", "synced"]
    assert any(w.startswith("odometry: incomplete") for w in manifest["warnings"])


def test_text_is_escaped(rendered: Path) -> None:
    page = rendered.read_text()
    assert "<script" not in page and "<b>bold" not in page
    assert esc(WARNING_TEXT) in _section(page, "decoded")
    assert esc(DAMAGE_LOST) in _section(page, "decoded")


def test_manifest_sections(rendered: Path) -> None:
    decoded = _section(rendered.read_text(), "decoded")
    for text in ("stage <code>decode</code>", "<td>strict</td>", "<code>imu/imu</code>", "imu_rows: 5",
                 "bag/bag.mcap", "1234", "no truth"):
        assert text in decoded, text
    rig_hash = open_shards(rendered.parents[1] / "decoded").manifest["inputs"]["rig"]
    assert rig_hash in decoded
    assert "not reported by this stage" in _section(rendered.read_text(), "synced")  # no input_damage key


def test_accuracy_table(rendered: Path) -> None:
    synced = _section(rendered.read_text(), "synced")
    accuracy = synced.split("Accuracy against truth</h3>", 1)[1].split("<h3>", 1)[0]
    rows = re.findall(r"<tr><td>([^<]*)</td><td class=\"num\"><span class=\"mono\">([^<]*)</span>", accuracy)
    assert rows == [("ate_m", "0.0123"), ("clock.cam0.max_ns", "40000"), ("clock.cam0.rms_ns", "17639.3")]
    assert "no truth" not in synced


def test_figures_embedded_once(rendered: Path) -> None:
    page = rendered.read_text()
    assert page.count('<img src="data:image/png;base64,') == 3  # gaps, clock (stream file and qa.figures), drift
    assert "clock residuals (qa/clock.png)" in page and "drift (qa/drift.png)" in page
    assert page.count('<video controls preload="metadata" src="data:video/mp4;base64,') == 1
    assert 'href="../decoded/cam0/preview.mp4"' in page


def test_large_media_linked(sequence: Path, render_page: RenderPage) -> None:
    page = render_page(sequence, embed_max_mb=0.0)
    assert "data:image" not in page and "data:video" not in page
    assert 'href="../synced/qa/clock.png"' in page and "over the 0 MiB embed limit" in page


def test_bad_media_reported_not_read(sequence: Path, render_page: RenderPage) -> None:
    with ShardWriter(sequence / "synced", "clock_sync", {}) as w:
        w.qa["figures"] = {"evil": "../decoded/qa/gaps.png", "gone": "qa/missing.png", "abs": "/etc/hostname.png"}
        w.add_file("cam0", "preview.mp4").write_bytes(b"not a video")
    synced = _section(render_page(sequence), "synced")
    assert "data:" not in synced
    assert synced.count("its path leaves the output directory; not read") == 2
    assert "gone (qa/missing.png): listed in the manifest but missing" in synced
    assert "not a readable video" in synced


def test_title_and_sequence_name(sequence: Path, render_page: RenderPage) -> None:
    page = render_page(sequence, title="Run <42>")
    assert "<title>Run &lt;42&gt;</title>" in page and f"sequence {SEQUENCE} " in page
    assert "OctoSense report: drive_01" in render_page(sequence)


def test_page_written_atomically(sequence: Path, render_page: RenderPage) -> None:
    render_page(sequence)
    out = sequence / "report"
    shards = open_shards(out, "report")
    assert shards.file("", PAGE_NAME) == out / PAGE_NAME
    assert sorted(p.name for p in out.iterdir()) == ["_manifest.json", PAGE_NAME]
    assert not list(sequence.glob(".report.partial-*"))
    first = (out / PAGE_NAME).read_bytes()
    assert render_page(sequence).encode() == first  # deterministic


def test_failed_write_keeps_previous_page(sequence: Path, render_page: RenderPage,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    before = render_page(sequence, title="first")
    manifest_before = (sequence / "report" / "_manifest.json").read_text()

    def boom(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("disk full")

    monkeypatch.setattr(ShardWriter, "set_info", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        render_page(sequence, title="second")
    assert (sequence / "report" / PAGE_NAME).read_text() == before
    assert (sequence / "report" / "_manifest.json").read_text() == manifest_before
    assert not list(sequence.glob(".report.partial-*"))


def test_new_stage_shows_up_without_code(sequence: Path) -> None:
    with ShardWriter(sequence / "odometry", "odometry", {"backend": "kiss_icp"}) as w:
        make_png(w.add_file("qa", "trajectory.png"), "trajectory")
        w.qa["accuracy"] = {"ate": {"rmse_m": 0.25}}
    from stages.report.stage import run

    assert run(ReportParams(), sequence_inputs(sequence), sequence / "report") == 0
    odometry = _section((sequence / "report" / PAGE_NAME).read_text(), "odometry")
    assert "stage <code>odometry</code>" in odometry and "ate.rmse_m" in odometry and "qa/trajectory.png" in odometry
    assert json.loads((sequence / "report" / "_manifest.json").read_text())["qa"]["outputs"]["odometry"] == "complete"


def test_no_inputs(tmp_path: Path) -> None:
    from stages.report.stage import run

    assert run(ReportParams(), {"raw": None}, tmp_path / "seq" / "report") == 0
    page = (tmp_path / "seq" / "report" / PAGE_NAME).read_text()
    assert "sequence seq · 0 of 1 stage outputs complete" in page


@pytest.mark.parametrize(("value", "text"), [(1.0, "1.0"), (0.0123, "0.0123"), (1e-9, "1e-09"), (3, "3"),
                                             (True, "true"), (None, "null"), ([1, "a"], '[1, "a"]')])
def test_format_value(value: object, text: str) -> None:
    assert format_value(value) == text
