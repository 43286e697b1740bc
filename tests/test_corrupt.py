"""Temporally correlated action noise, physics consistency after re-simulation, and the CLIs end to end."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_contrastive.annotation.corruption import corrupt_episodes
from lerobot_contrastive.pusht import goal_coverage, replay
from lerobot_contrastive.data.simulated import simulate_episodes
from lerobot_contrastive.data.zarr_import import read_zarr_episodes
from tests.processes import run_command

BIN = Path(__file__).resolve().parents[1] / ".venv" / "bin"


@pytest.fixture(scope="module")
def episodes():
    return simulate_episodes(6, 40, seed=3)


@pytest.mark.parametrize("kind", ["ou", "bias"])
def test_corruption_is_resimulated_and_physically_consistent(episodes, kind):
    new, corrupted = corrupt_episodes(episodes, p=1.0, seed=0, kind=kind)
    assert corrupted.all()
    for old, ep in zip(episodes, new, strict=False):
        np.testing.assert_array_equal(ep.states[0], old.states[0])
        assert np.abs(ep.actions - old.actions).mean() > 5.0  # the noise is there (px)
        np.testing.assert_allclose(replay(ep.states[0], ep.actions), ep.states, atol=1e-3)


def test_noise_is_temporally_correlated(episodes):
    new, _ = corrupt_episodes(episodes, p=1.0, seed=0, kind="ou")
    noise = np.concatenate([(n.actions - o.actions)[:, 0] for n, o in zip(new, episodes, strict=False)])
    lag1 = np.corrcoef(noise[:-1], noise[1:])[0, 1]
    assert lag1 > 0.6


def test_same_seed_same_corruption_and_p_extremes(episodes):
    a, ca = corrupt_episodes(episodes, p=0.5, seed=7)
    b, cb = corrupt_episodes(episodes, p=0.5, seed=7)
    c, _ = corrupt_episodes(episodes, p=1.0, seed=8)
    np.testing.assert_array_equal(ca, cb)
    assert all(np.array_equal(x.actions, y.actions) for x, y in zip(a, b, strict=False))
    d, _ = corrupt_episodes(episodes, p=1.0, seed=7)
    assert not any(np.array_equal(x.actions, y.actions) for x, y in zip(c, d, strict=False))
    clean, none = corrupt_episodes(episodes, p=0.0, seed=7)
    assert not none.any() and all(x is y for x, y in zip(clean, episodes, strict=False))


def test_keep_intact_keeps_exactly_k_drawn_by_the_seed(episodes):
    _, a = corrupt_episodes(episodes, p=None, seed=1, keep_intact=2)
    _, b = corrupt_episodes(episodes, p=None, seed=1, keep_intact=2)
    draws = {tuple(corrupt_episodes(episodes, p=None, seed=s, keep_intact=2)[1]) for s in range(8)}
    assert (~a).sum() == 2 and np.array_equal(a, b) and len(draws) > 1  # exactly K, by the seed
    new, none = corrupt_episodes(episodes, p=None, seed=1, keep_intact=len(episodes))
    assert not none.any() and all(x is y for x, y in zip(new, episodes, strict=True))
    assert corrupt_episodes(episodes, p=None, seed=1, keep_intact=0)[1].all()


@pytest.mark.parametrize(("p", "keep", "match"), [(0.3, 2, "exactly one of p and keep_intact"),
                                                  (None, None, "exactly one of p and keep_intact"),
                                                  (None, 7, r"keep_intact must be in \[0, 6\]")])  # fmt: skip
def test_keep_intact_and_p_bad_combinations_are_errors(episodes, p, keep, match):
    with pytest.raises(ValueError, match=match):
        corrupt_episodes(episodes, p=p, seed=0, keep_intact=keep)


@pytest.mark.parametrize("p", [-0.1, 1.5])
def test_p_outside_unit_interval_is_an_error(episodes, p):
    with pytest.raises(ValueError, match="p must be in"):
        corrupt_episodes(episodes, p=p, seed=0)


def test_corrupted_real_demos_score_worse(pusht_zarr):
    eps = read_zarr_episodes(pusht_zarr, episodes=range(8))
    new, _ = corrupt_episodes(eps, p=1.0, seed=0)
    final = lambda es: np.array([goal_coverage(e.states[-1:, 2:])[0] for e in es])  # noqa: E731
    assert final(new).mean() < final(eps).mean() - 0.1


def run_cli(name, *args):
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    proc = run_command([str(BIN / name), *args], 120, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]


@pytest.mark.slow
def test_cli_import_then_corrupt_end_to_end(pusht_zarr, tmp_path):
    src, dst = tmp_path / "src", tmp_path / "dst"
    run_cli(
        "lerobot-contrastive-import",
        f"--zarr_path={pusht_zarr}",
        "--repo_id=local/src",
        f"--root={src}",
        "--episodes=[0,1,2]",
    )
    assert LeRobotDataset("local/src", root=src).num_episodes == 3
    run_cli(
        "lerobot-contrastive-corrupt",
        "--repo_id=local/src",
        f"--root={src}",
        "--new_repo_id=local/dst",
        f"--new_root={dst}",
        "--p=1.0",
        "--seed=0",
        "--kind=bias",
    )
    ds = LeRobotDataset("local/dst", root=dst)
    assert ds.num_episodes == 3 and bool(ds[0]["quality.corrupted"])
    report = json.loads((dst / "meta" / "corruption.json").read_text())
    assert [e["corrupted"] for e in report["episodes"]] == [True, True, True]
    assert report["config"]["kind"] == "bias"
    src_ds = LeRobotDataset("local/src", root=src)
    assert not np.allclose(ds[10]["action"].numpy(), src_ds[10]["action"].numpy())
