"""Fixtures of the report tests: a fresh test sequence (`sequence.py`), and its rendered page."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from tests.stages.report.sequence import build_sequence, sequence_inputs


@pytest.fixture
def sequence(tmp_path: Path) -> Path:
    """A fresh test sequence in `tmp_path` (tests may change it)."""
    return build_sequence(tmp_path)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The report page of a test sequence rendered with the default parameters (read-only)."""
    from stages.report.params import ReportParams
    from stages.report.stage import run

    seq = build_sequence(tmp_path_factory.mktemp("report"))
    assert run(ReportParams(), sequence_inputs(seq), seq / "report") == 0
    return seq / "report" / "report.html"


@pytest.fixture
def render_page() -> Callable[..., str]:
    """Render `seq`'s report with `ReportParams(**params)` into `seq/report`; returns the page text."""
    from stages.report.params import ReportParams
    from stages.report.stage import run

    def render(seq: Path, **params: object) -> str:
        assert run(ReportParams(**params), sequence_inputs(seq), seq / "report") == 0  # type: ignore[arg-type]
        return (seq / "report" / "report.html").read_text(encoding="utf-8")

    return render
