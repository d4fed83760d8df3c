"""Shared test helpers: the real-data fixture folder (../shared/fixtures relative to the repo root)."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
FIXTURES_DIR = REPO_ROOT.parent / "shared" / "fixtures"


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    """The shared real-recording fixtures; skips the test when the folder is absent."""
    if not FIXTURES_DIR.is_dir():
        pytest.skip(f"real-data fixtures not found at {FIXTURES_DIR} (CI provides ../shared/fixtures)")
    return FIXTURES_DIR


def _simulate(out: Path, preset: str, duration_s: float, seed: int, faults: tuple[str, ...]) -> Path:
    from stages.simulate.presets import get_preset
    from stages.simulate.run import simulate

    simulate(get_preset(preset, duration_s), seed, faults, out)
    return out


MINI_FAULTS_DURATION_S = 8.0  # the shortest drive the trajectory model allows; keeps CI fast


@pytest.fixture(scope="session")
def mini_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The `mini` recording (15 s, seed 0) with the sync faults the clock-sync accuracy bounds are stated for
    (spurious trigger edges, a missed PPS): DIR with bag/, rig/, truth/."""
    return _simulate(tmp_path_factory.mktemp("mini") / "run", "mini", 15.0, 0, ("spurious_edges", "missed_pps"))


@pytest.fixture(scope="session")
def mini_faults_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short `mini` recording (8 s, seed 0) with the rendered-sensor and message faults."""
    faults = ("lidar_packet_loss", "evt3_time_high_corruption", "dropped_messages")
    return _simulate(tmp_path_factory.mktemp("mini_faults") / "run", "mini", MINI_FAULTS_DURATION_S, 0, faults)


@pytest.fixture(scope="session")
def sync_faults_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated `sync` recording (30 s, seed 2) with the sync and message faults."""
    faults = ("spurious_edges", "missed_pps", "dropped_messages")
    return _simulate(tmp_path_factory.mktemp("sync_faults") / "run", "sync", 30.0, 2, faults)
