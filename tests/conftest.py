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
