"""Fixtures of the ground-truth tests: the stage run once (session-scoped) on the seed-11 mini sequence with its
odometry (`odo_default_run`, tests/conftest.py), scored against truth with the reference method beside ours.

Seed 11 is not the seed-0 recording the other stages' output tests see, so the accuracy bounds are not tuned
to it. Fixture names end in `_run`, so every test using them is `slow`.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from stages.ground_truth.params import GroundTruthParams

# Scored frames, evenly spread over the 15 s (the reference method labels only these; ours labels every sample).
EVAL_FRAMES = 40


@pytest.fixture(scope="session")
def gt_seed11_run(odo_seed11_run: Path, odo_seed11_synced: tuple[Path, Path], odo_default_run: Path,
                  tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ground-truth output (default params, `EVAL_FRAMES` scored frames) of the seed-11 mini sequence."""
    from stages.ground_truth.stage import run

    decoded, synced = odo_seed11_synced
    out = tmp_path_factory.mktemp("gt_seed11") / "ground_truth"
    inputs = {"odometry": odo_default_run, "synced": synced, "decoded": decoded, "rig": odo_seed11_run / "rig",
              "truth": odo_seed11_run / "truth"}
    assert run(replace(GroundTruthParams(), max_eval_frames=EVAL_FRAMES), inputs, out) == 0
    return out
