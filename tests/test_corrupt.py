"""Temporally correlated action noise, physics consistency after re-simulation, and the CLIs end to end."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_contrastive.annotation.corruption import corrupt, departure_px
from lerobot_contrastive.annotation.noise import ou_noise
from lerobot_contrastive.pusht import goal_coverage, replay
from lerobot_contrastive.data.parquet_columns import read_columns
from lerobot_contrastive.data.simulated import simulate_episodes
from lerobot_contrastive.data.zarr_import import read_zarr_episodes
from tests.processes import run_command



@pytest.fixture(scope="module")
def episodes():
    return simulate_episodes(6, 40, seed=3)


@pytest.mark.parametrize("kind", ["ou", "bias"])
def test_corruption_is_resimulated_and_physically_consistent(episodes, kind):
    made = corrupt(episodes, p=1.0, seed=0, kind=kind)
    new, corrupted = made.episodes, made.corrupted
    assert corrupted.all()
    for old, ep in zip(episodes, new, strict=False):
        np.testing.assert_array_equal(ep.states[0], old.states[0])
        assert np.abs(ep.actions - old.actions).mean() > 5.0  # the noise is there (px)
        np.testing.assert_allclose(replay(ep.states[0], ep.actions), ep.states, atol=1e-3)


@pytest.mark.parametrize("kind", ["ou", "bias"])
def test_window_marks_the_noised_frames_and_the_later_departure_not_the_prefix(episodes, kind):
    result = corrupt(episodes, p=1.0, seed=2, kind=kind, magnitude=40.0, window=8)
    departed_later = 0
    for old, ep, (start, stop), marked in zip(episodes, result.episodes, result.windows, result.frames, strict=True):
        assert stop - start == 8 and marked.shape == (len(old.actions),)
        np.testing.assert_array_equal(ep.actions[:start], old.actions[:start])  # untouched prefix ...
        np.testing.assert_array_equal(ep.actions[stop:], old.actions[stop:])  # ... and suffix actions
        np.testing.assert_allclose(ep.states[: start + 1], old.states[: start + 1], atol=0.05)  # px
        assert not marked[:start].any() and marked[start:stop].all()
        gap = departure_px(old.states.astype(np.float64), ep.states.astype(np.float64))
        np.testing.assert_array_equal(marked[stop:], gap[stop:] > 5.0)  # the effect after re-simulation
        departed_later += int(marked[stop:].any())
    assert departed_later >= 3  # pushed blocks stay where the noise left them


def test_departure_tolerance_and_whole_episode_marks(episodes):
    strict = corrupt(episodes, p=1.0, seed=2, kind="bias", window=8, departure_tol=1e9)
    assert all(m.sum() == 8 for m in strict.frames)  # nothing departs by 1e9 px: the window alone
    whole = corrupt(episodes, p=0.5, seed=7)
    for bad, window, marked in zip(whole.corrupted, whole.windows, whole.frames, strict=True):
        assert marked.all() if bad else not marked.any()
        assert window == ((0, len(marked)) if bad else None)


def test_whole_episode_noise_draws_are_unchanged(episodes):
    """Without a window the seed gives the same datasets as before windows existed (the grids' data seeds)."""
    made = corrupt(episodes, p=0.5, seed=7)
    new, corrupted = made.episodes, made.corrupted
    rng = np.random.default_rng(7)
    flags = rng.random(len(episodes)) < 0.5
    np.testing.assert_array_equal(corrupted, flags)
    for old, ep, bad in zip(episodes, new, flags, strict=True):
        expected = np.clip(old.actions + ou_noise(len(old.actions), rng), 0, 512) if bad else old.actions
        np.testing.assert_allclose(ep.actions, expected, atol=1e-4)


@pytest.mark.parametrize(("kwargs", "match"), [({"window": 0}, "window must be"),
                                               ({"departure_tol": -1.0}, "departure_tol must be")])  # fmt: skip
def test_bad_window_or_tolerance_is_an_error(episodes, kwargs, match):
    with pytest.raises(ValueError, match=match):
        corrupt(episodes, p=1.0, seed=0, **kwargs)


def test_noise_is_temporally_correlated(episodes):
    new = corrupt(episodes, p=1.0, seed=0, kind="ou").episodes
    noise = np.concatenate([(n.actions - o.actions)[:, 0] for n, o in zip(new, episodes, strict=False)])
    lag1 = np.corrcoef(noise[:-1], noise[1:])[0, 1]
    assert lag1 > 0.6


def test_same_seed_same_corruption_and_p_extremes(episodes):
    made = corrupt(episodes, p=0.5, seed=7)
    a, ca = made.episodes, made.corrupted
    made = corrupt(episodes, p=0.5, seed=7)
    b, cb = made.episodes, made.corrupted
    c = corrupt(episodes, p=1.0, seed=8).episodes
    np.testing.assert_array_equal(ca, cb)
    assert all(np.array_equal(x.actions, y.actions) for x, y in zip(a, b, strict=False))
    d = corrupt(episodes, p=1.0, seed=7).episodes
    assert not any(np.array_equal(x.actions, y.actions) for x, y in zip(c, d, strict=False))
    made = corrupt(episodes, p=0.0, seed=7)
    clean, none = made.episodes, made.corrupted
    assert not none.any() and all(x is y for x, y in zip(clean, episodes, strict=False))


def test_keep_intact_keeps_exactly_k_drawn_by_the_seed(episodes):
    a = corrupt(episodes, p=None, seed=1, keep_intact=2).corrupted
    b = corrupt(episodes, p=None, seed=1, keep_intact=2).corrupted
    draws = {tuple(corrupt(episodes, p=None, seed=s, keep_intact=2).corrupted) for s in range(8)}
    assert (~a).sum() == 2 and np.array_equal(a, b) and len(draws) > 1  # exactly K, by the seed
    made = corrupt(episodes, p=None, seed=1, keep_intact=len(episodes))
    new, none = made.episodes, made.corrupted
    assert not none.any() and all(x is y for x, y in zip(new, episodes, strict=True))
    assert corrupt(episodes, p=None, seed=1, keep_intact=0).corrupted.all()


@pytest.mark.parametrize(("p", "keep", "match"), [(0.3, 2, "exactly one of p and keep_intact"),
                                                  (None, None, "exactly one of p and keep_intact"),
                                                  (None, 7, r"keep_intact must be in \[0, 6\]")])  # fmt: skip
def test_keep_intact_and_p_bad_combinations_are_errors(episodes, p, keep, match):
    with pytest.raises(ValueError, match=match):
        corrupt(episodes, p=p, seed=0, keep_intact=keep)


@pytest.mark.parametrize("p", [-0.1, 1.5])
def test_p_outside_unit_interval_is_an_error(episodes, p):
    with pytest.raises(ValueError, match="p must be in"):
        corrupt(episodes, p=p, seed=0)


def test_corrupted_real_demos_score_worse(pusht_zarr):
    eps = read_zarr_episodes(pusht_zarr, episodes=range(8))
    new = corrupt(eps, p=1.0, seed=0).episodes
    final = lambda es: np.array([goal_coverage(e.states[-1:, 2:])[0] for e in es])  # noqa: E731
    assert final(new).mean() < final(eps).mean() - 0.1


def run_cli(bin_dir: Path, name: str, *args: str) -> None:
    """Runs console script `name` of `bin_dir` (the script server's, tests/script_server.py); it must succeed."""
    env = dict(os.environ, HF_HUB_OFFLINE="1")
    proc = run_command([str(bin_dir / name), *args], 120, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]


@pytest.mark.slow
def test_cli_import_then_corrupt_end_to_end(pusht_zarr, tmp_path, script_server):
    src, dst = tmp_path / "src", tmp_path / "dst"
    run_cli(
        script_server.bin,
        "lerobot-contrastive-import",
        f"--zarr_path={pusht_zarr}",
        "--repo_id=local/src",
        f"--root={src}",
        "--episodes=[0,1,2]",
    )
    assert LeRobotDataset("local/src", root=src).num_episodes == 3
    run_cli(
        script_server.bin,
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
    windowed = tmp_path / "windowed"
    run_cli(script_server.bin, "lerobot-contrastive-corrupt", "--repo_id=local/src", f"--root={src}", "--new_repo_id=local/windowed",
            f"--new_root={windowed}", "--p=1.0", "--seed=0", "--kind=bias", "--window=20")  # fmt: skip
    report = json.loads((windowed / "meta" / "corruption.json").read_text())
    columns = read_columns(windowed, ["episode_index", "quality.corrupted"])
    for e in report["episodes"]:
        flags = columns["quality.corrupted"][columns["episode_index"] == e["episode_index"]].reshape(-1)
        start, stop = e["window"]
        assert stop - start == 20 and flags.sum() == e["corrupted_frames"]
        assert not flags[:start].any() and flags[start:stop].all()
