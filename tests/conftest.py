"""Shared fixtures. Real-data tests skip with a reason when ../shared (a user's fresh clone) is absent."""

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
PUSHT_ZARR = REPO_ROOT.parent / "shared" / "data" / "pusht" / "pusht_cchi_v7_replay.zarr"


@pytest.fixture(scope="session")
def pusht_zarr() -> Path:
    """The 206 real Push-T demonstrations (Diffusion Policy zarr), or a skip when absent."""
    if not PUSHT_ZARR.exists():
        pytest.skip(f"real Push-T demonstrations not found at {PUSHT_ZARR} (shared data is absent)")
    return PUSHT_ZARR
