"""Shared test helpers: the real-data fixture folder (../shared/fixtures relative to the repo root) and the
suite-wide simulated recordings (session-scoped: each is simulated once per test run, whoever asks first).

Every test that uses a simulated recording (directly or through a fixture built on one) is marked `slow`
automatically, so `make test-fast` (`pytest -m "not slow"`) leaves out exactly the tests that need one.
"""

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
SYNC_SHORT_S = 20.0


@pytest.fixture(scope="session")
def mini_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The `mini` recording (15 s, seed 0) with the sync faults the clock-sync accuracy bounds are stated for
    (spurious trigger edges, a missed PPS): DIR with bag/, rig/, truth/."""
    return _simulate(tmp_path_factory.mktemp("mini") / "run", "mini", 15.0, 0, ("spurious_edges", "missed_pps"))


@pytest.fixture(scope="session")
def mini_decoded(mini_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The `mini_run` recording decoded (with its rig bundle), default decode parameters."""
    from tests.helpers.stage_runs import decode_run

    return decode_run(mini_run, tmp_path_factory.mktemp("mini_decoded") / "decoded")


@pytest.fixture(scope="session")
def mini_synced(mini_run: Path, mini_decoded: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`mini_decoded` clock-synced with the default parameters (strict; events mapped on read), with its truth."""
    from stages.clock_sync.config import ClockSyncParams
    from tests.helpers.stage_runs import clock_sync

    out = tmp_path_factory.mktemp("mini_synced") / "synced"
    assert clock_sync(mini_decoded, mini_run, out, ClockSyncParams(strict=True), mini_run / "truth") == 0
    return out


@pytest.fixture(scope="session")
def mini_faults_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short `mini` recording (8 s, seed 0) with the rendered-sensor and message faults."""
    faults = ("lidar_packet_loss", "evt3_time_high_corruption", "dropped_messages")
    return _simulate(tmp_path_factory.mktemp("mini_faults") / "run", "mini", MINI_FAULTS_DURATION_S, 0, faults)


@pytest.fixture(scope="session")
def sync_dropped_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 20 s `sync` recording (seed 3) with 2 % of the IMU/GPS messages dropped."""
    return _simulate(tmp_path_factory.mktemp("sync_dropped") / "run", "sync", SYNC_SHORT_S, 3, ("dropped_messages",))


@pytest.fixture(scope="session")
def sync_truncated_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`sync_dropped_run` again with its final MCAP chunk cut in half (the same messages up to the cut)."""
    faults = ("dropped_messages", "truncated_final_chunk")
    return _simulate(tmp_path_factory.mktemp("sync_truncated") / "run", "sync", SYNC_SHORT_S, 3, faults)


@pytest.fixture(scope="session")
def sync_faults_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated `sync` recording (30 s, seed 2) with the sync and message faults."""
    faults = ("spurious_edges", "missed_pps", "dropped_messages")
    return _simulate(tmp_path_factory.mktemp("sync_faults") / "run", "sync", 30.0, 2, faults)


SEED11 = 11
SEED11_DURATION_S = 15.0


@pytest.fixture(scope="session")
def odo_seed11_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A `mini` recording (15 s, seed 11, no faults) that only the accuracy tests of odometry and ground truth use
    (not tuned to the seed-0 recording the output tests see)."""
    from stages.simulate.presets import get_preset
    from stages.simulate.run import simulate

    out = tmp_path_factory.mktemp("odo_seed11") / "run"
    simulate(get_preset("mini", SEED11_DURATION_S), SEED11, (), out)
    return out


@pytest.fixture(scope="session")
def odo_seed11_synced(odo_seed11_run: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(decoded, synced) of `odo_seed11_run`."""
    from tests.helpers.stage_runs import decode_and_sync

    return decode_and_sync(odo_seed11_run, tmp_path_factory.mktemp("odo_seed11_work"))


@pytest.fixture(scope="session")
def odo_default_run(odo_seed11_run: Path, odo_seed11_synced: tuple[Path, Path],
                    tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The odometry output of `odo_seed11_run` with the stage's defaults (kiss-icp + refinement), with truth."""
    from stages.odometry.params import OdometryParams
    from tests.helpers.stage_runs import odometry

    decoded, synced = odo_seed11_synced
    return odometry(odo_seed11_run, decoded, synced, tmp_path_factory.mktemp("odo_default") / "odometry",
                    OdometryParams())



GT_EVAL_FRAMES = 40  # scored frames, evenly spread over the 15 s (the reference method labels only these)


@pytest.fixture(scope="session")
def gt_seed11_run(odo_seed11_run: Path, odo_seed11_synced: tuple[Path, Path], odo_default_run: Path,
                  tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ground-truth output (default params, `GT_EVAL_FRAMES` scored frames) of the seed-11 mini sequence."""
    from dataclasses import replace

    from stages.ground_truth.params import GroundTruthParams
    from stages.ground_truth.stage import run

    decoded, synced = odo_seed11_synced
    out = tmp_path_factory.mktemp("gt_seed11") / "ground_truth"
    inputs = {"odometry": odo_default_run, "synced": synced, "decoded": decoded, "rig": odo_seed11_run / "rig",
              "truth": odo_seed11_run / "truth"}
    assert run(replace(GroundTruthParams(), max_eval_frames=GT_EVAL_FRAMES), inputs, out) == 0
    return out


@pytest.fixture(scope="session")
def events_seed11_run(odo_seed11_run: Path, odo_seed11_synced: tuple[Path, Path],
                      tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The events output (default params) of the seed-11 mini sequence."""
    from stages.events.params import EventsParams
    from stages.events.stage import run

    decoded, synced = odo_seed11_synced
    out = tmp_path_factory.mktemp("events_seed11") / "events"
    inputs = {"decoded": decoded, "synced": synced, "rig": odo_seed11_run / "rig", "truth": odo_seed11_run / "truth"}
    assert run(EventsParams(), inputs, out) == 0
    return out


@pytest.fixture(scope="session")
def windows_seed11_run(odo_seed11_run: Path, odo_seed11_synced: tuple[Path, Path], odo_default_run: Path,
                       events_seed11_run: Path, gt_seed11_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The windows output (default params) of the seed-11 mini sequence: the tokenizers' training data."""
    from stages.windows.params import WindowsParams
    from stages.windows.stage import run

    decoded, synced = odo_seed11_synced
    out = tmp_path_factory.mktemp("windows_seed11") / "seed11" / "windows"
    inputs = {"odometry": odo_default_run, "synced": synced, "decoded": decoded, "events": events_seed11_run,
              "ground_truth": gt_seed11_run, "rig": odo_seed11_run / "rig"}
    assert run(WindowsParams(), inputs, out) == 0
    return out


def _needs_recording(item: pytest.Item) -> bool:
    """True when the test uses a simulated recording: a fixture whose name ends in `_run`, or one built on one
    (decoded/synced variants; pytest's fixture closure lists every fixture a test depends on)."""
    names = getattr(item, "fixturenames", ())
    return any(n.endswith(("_run", "_decoded", "_synced")) for n in names)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test that needs a simulated recording `slow` (see the module docstring)."""
    for item in items:
        if _needs_recording(item):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def tokenizers_seed11(windows_seed11_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The four tiny tokenizers briefly trained (20 steps each) on the seed-11 windows: `<dir>/<modality>`, the
    inputs of the stages that apply frozen tokenizers (their quality is tests/stages/train_tokenizer's business)."""
    from dataclasses import replace

    from stages.train_tokenizer.params import TrainTokenizerParams
    from stages.train_tokenizer.stage import run

    root = tmp_path_factory.mktemp("tokenizers_seed11") / "tokenizers"
    data = windows_seed11_run.parent.parent  # <data>/seed11/windows
    for modality in ("rgb", "events", "lidar", "imu"):
        params = replace(TrainTokenizerParams(), modality=modality, sequences=("seed11",), steps=20, num_workers=0,
                         threads=1, figure=False)  # type: ignore[arg-type]
        assert run(params, {"data": data}, root / modality) == 0
    return root


@pytest.fixture(scope="session")
def tokens_seed11(windows_seed11_run: Path, tokenizers_seed11: Path) -> Path:
    """The token targets of the seed-11 windows (from `tokenizers_seed11`, one thread), written beside them as
    `<data>/seed11/tokens`: the data folder then holds what the MAE trains on."""
    from dataclasses import replace

    from stages.tokens.params import TokensParams
    from stages.tokens.stage import run

    out = windows_seed11_run.parent / "tokens"
    assert run(replace(TokensParams(), threads=1), {"windows": windows_seed11_run, "tokenizers": tokenizers_seed11},
               out) == 0
    return out


@pytest.fixture(scope="session")
def mae_seed11(tokens_seed11: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny late-fusion MAE briefly trained (12 steps, one thread) on the seed-11 windows and tokens: the input
    of the stages that apply a trained encoder (what it learns is tests/stages/train_mae's business)."""
    from dataclasses import replace

    from stages.train_mae.params import TrainMaeParams
    from stages.train_mae.stage import run

    data = tokens_seed11.parent.parent
    out = tmp_path_factory.mktemp("mae_seed11") / "mae" / "late"
    params = replace(TrainMaeParams(), variant="late", sequences=("seed11",), steps=12, batch_size=4, threads=1,
                     eval_masks=1)
    assert run(params, {"data": data, "tokens": data}, out) == 0
    return out
