"""Fixtures of the events stage tests: the events stage run on the suite-wide decoded and clock-synced mini
recording (`mini_decoded`, `mini_synced` of tests/conftest.py) with the default parameters (truth given, QA on)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def events_inputs(mini_run: Path, mini_decoded: Path, mini_synced: Path) -> dict[str, Path | None]:
    """The events stage's inputs for the suite-wide mini recording (tests/conftest.py), with truth."""
    return {"decoded": mini_decoded, "synced": mini_synced, "rig": mini_run / "rig",
            "truth": mini_run / "truth"}


@pytest.fixture(scope="session")
def events_mini(events_inputs: dict[str, Path | None], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The events stage's output on the mini recording (default parameters)."""
    from stages.events.params import EventsParams
    from stages.events.stage import run

    out = tmp_path_factory.mktemp("events_mini") / "events"
    assert run(EventsParams(), events_inputs, out) == 0
    return out
