"""Fixtures of the odometry tests: simulated recordings decoded and clock-synced (session-scoped), and stage runs.

`mini_run` (tests/conftest.py, seed 0) serves the output and error tests; the accuracy bound is checked on a
mini sequence with a seed the output tests do not use (`odo_seed11_run`, `odo_default_run`: tests/conftest.py,
shared with the ground-truth accuracy test), so it is not tuned to the recording the other tests see.
Fixture names end in `_run` / `_decoded` / `_synced`, so every test using them is `slow`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from stages.odometry.params import OdometryParams
from tests.helpers.stage_runs import odometry


@pytest.fixture(scope="session")
def odo_mini_synced(mini_decoded: Path, mini_synced: Path) -> tuple[Path, Path]:
    """(decoded, synced) of `mini_run`: the suite-wide ones of tests/conftest.py."""
    return mini_decoded, mini_synced


@pytest.fixture(scope="session")
def odo_first_pass_run(mini_run: Path, odo_mini_synced: tuple[Path, Path],
                       tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The odometry output of `mini_run`: kiss-icp first pass only (fast), with truth, deskewed scans."""
    decoded, synced = odo_mini_synced
    params = replace(OdometryParams(), refine_passes=0, scans_per_chunk=16)
    return odometry(mini_run, decoded, synced, tmp_path_factory.mktemp("odo_first") / "odometry", params)


@pytest.fixture(scope="session")
def odo_rko_run(odo_seed11_run: Path, odo_seed11_synced: tuple[Path, Path],
                tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The odometry output of `odo_seed11_run` with backend rko_lio (else the defaults), poses only."""
    decoded, synced = odo_seed11_synced
    params = replace(OdometryParams(), backend="rko_lio", write_scans=False, figure=False)
    return odometry(odo_seed11_run, decoded, synced, tmp_path_factory.mktemp("odo_rko") / "odometry", params)
