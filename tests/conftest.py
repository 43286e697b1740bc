"""Shared fixtures and the test order. Real-data tests skip with a reason when ../shared (a user's fresh clone) is
absent."""

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
PUSHT_ZARR = REPO_ROOT.parent / "shared" / "data" / "pusht" / "pusht_cchi_v7_replay.zarr"

# scripts/test.sh runs the suite in pytest-xdist workers, one test module at a time per worker (`--dist loadscope
# --no-loadscope-reorder`), in the order below: the modules of the longest runs first, those tests first in their
# module, so that they overlap instead of ending the run one after another (the interrupted Hub pushes mostly wait on
# huggingface_hub's retries, beside the other worker's training); then the other modules in file order. A prefix
# names a test or a whole module. Order by the durations of the slowest tests and modules (`--durations`) once the
# end-to-end runs went through the script server (tests/script_server.py).
START_FIRST = (
    "tests/test_grid_setting_c.py::test_micro_setting_c_dev_sweep_test_grid_two_seeds_and_resume",
    "tests/test_experiments.py::test_micro_grid_end_to_end_and_resume",
    "tests/test_lerobot_integration.py",
    "tests/test_bad_inputs.py::test_an_interrupted_push_fails_on_one_line_and_keeps_the_checkpoint",
    "tests/test_benchmarks.py::test_distillation_micro",
    "tests/test_examples.py",
    "tests/test_multiprocess.py",
    "tests/test_hub.py",
    "tests/test_grid_setting_d.py",
    "tests/test_images_end_to_end.py",
)

if "PYTEST_XDIST_WORKER" in os.environ:  # the workers share the cores: one thread each, and in what they start
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Sorts the modules by their first START_FIRST match, then the tests of a module by theirs (stable: the rest
    keep their order), so a module stays in one piece."""

    def rank(item: pytest.Item) -> int:
        return next((i for i, prefix in enumerate(START_FIRST) if item.nodeid.startswith(prefix)), len(START_FIRST))

    module_rank: dict[Path, int] = {}
    for item in items:
        module_rank[item.path] = min(module_rank.get(item.path, len(START_FIRST)), rank(item))
    items.sort(key=lambda item: (module_rank[item.path], rank(item)))


@pytest.fixture(scope="session")
def pusht_zarr() -> Path:
    """The 206 real Push-T demonstrations (Diffusion Policy zarr), or a skip when absent."""
    if not PUSHT_ZARR.exists():
        pytest.skip(f"real Push-T demonstrations not found at {PUSHT_ZARR} (shared data is absent)")
    return PUSHT_ZARR


@pytest.fixture(scope="session")
def script_server(tmp_path_factory):
    """A python (`.python`) and a bin/ (`.bin`) whose LeRobot and dataset console scripts are forks of one process
    that imported them (tests/script_server.py): the grid, benchmark and example runs start ~60 of them, each of
    which would spend ~10 s of a core importing LeRobot for a few training steps. One per pytest worker. With
    FRESH_SCRIPTS=1 (or outside a virtual environment): the installed scripts, each a fresh process."""
    from tests.script_server import script_runner

    with script_runner(tmp_path_factory.mktemp("script_server")) as server:
        yield server


def annotated_simulation(root: Path, episodes: int, steps: int) -> Path:
    """A tiny annotated dataset (`local/sim_annotated`) of scripted gym-pusht demos under `root`; its path."""
    from lerobot_contrastive.annotation.annotate import annotate_dataset
    from lerobot_contrastive.data.simulated import simulate_episodes
    from lerobot_contrastive.data.zarr_import import write_pusht_dataset

    write_pusht_dataset(simulate_episodes(episodes, steps, seed=0), "local/sim", root / "raw")
    # k = 1: a threshold tight enough that the few scripted demos include bad-labelled ones for the contrast.
    annotate_dataset("local/sim", root / "raw", "local/sim_annotated", root / "annotated", k=1.0)
    return root / "annotated"
