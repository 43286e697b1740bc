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


def annotated_simulation(root: Path, episodes: int, steps: int) -> Path:
    """A tiny annotated dataset (`local/sim_annotated`) of scripted gym-pusht demos under `root`; its path."""
    from lerobot_contrastive.annotation.annotate import annotate_dataset
    from lerobot_contrastive.data.simulated import simulate_episodes
    from lerobot_contrastive.data.zarr_import import write_pusht_dataset

    write_pusht_dataset(simulate_episodes(episodes, steps, seed=0), "local/sim", root / "raw")
    # k = 1: a threshold tight enough that the few scripted demos include bad-labelled ones for the contrast.
    annotate_dataset("local/sim", root / "raw", "local/sim_annotated", root / "annotated", k=1.0)
    return root / "annotated"
