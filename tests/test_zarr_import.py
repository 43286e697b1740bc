"""Zarr -> LeRobotDataset import, read-back and error cases (push_to_hub: test_hub.py)."""

import json
import shutil

import numpy as np
import pytest
import zarr
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_contrastive.pusht import goal_coverage, reward_from_coverage
from lerobot_contrastive.data.simulated import simulate_episodes
from lerobot_contrastive.data.zarr_import import (
    import_zarr,
    read_dataset_episodes,
    read_zarr_episodes,
    write_pusht_dataset,
)


@pytest.fixture(scope="module")
def sim_episodes():
    return simulate_episodes(2, 30, seed=0)


def test_simulated_episodes_are_deterministic_and_shaped(sim_episodes):
    again = simulate_episodes(2, 30, seed=0)
    other = simulate_episodes(2, 30, seed=1)
    assert sim_episodes[0].states.shape == (30, 5) and sim_episodes[0].actions.shape == (30, 2)
    assert all(np.array_equal(a.states, b.states) for a, b in zip(sim_episodes, again, strict=False))
    assert not np.array_equal(sim_episodes[0].states, other[0].states)
    assert np.abs(np.diff(sim_episodes[0].states[:, :2], axis=0)).max() > 1.0  # the pusher moves


def test_write_simulated_dataset_features_and_values(tmp_path, sim_episodes):
    flags = [np.full(len(ep.actions), i == 1) for i, ep in enumerate(sim_episodes)]
    ds = write_pusht_dataset(
        sim_episodes, "local/sim", tmp_path / "ds", extra_frame_features={"quality.corrupted": flags}
    )
    f = ds.meta.features
    assert f["observation.state"]["shape"] == (2,) and f["observation.environment_state"]["shape"] == (16,)
    assert f["simulator.state"]["names"] == ["agent_x", "agent_y", "block_x", "block_y", "block_angle"]
    assert f["next.done"]["dtype"] == "bool" and f["quality.corrupted"]["dtype"] == "bool"
    assert {k for k in f if k.startswith("observation.")} == {"observation.state", "observation.environment_state"}
    assert ds.fps == 10 and ds.num_episodes == 2 and ds.num_frames == 60
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left
    last = ds[29]
    assert bool(last["next.done"]) and not bool(ds[28]["next.done"])
    assert bool(ds[30]["quality.corrupted"]) and not bool(ds[0]["quality.corrupted"])
    states = sim_episodes[0].states
    expected = reward_from_coverage(goal_coverage(states[[6], 2:]))[0]  # reward of frame 5 = coverage after action 5
    assert float(ds[5]["next.reward"]) == pytest.approx(expected, abs=1e-6)
    back = read_dataset_episodes(tmp_path / "ds", "local/sim")
    np.testing.assert_array_equal(back[1].states, sim_episodes[1].states)
    np.testing.assert_array_equal(back[1].actions, sim_episodes[1].actions)


def test_refuses_existing_root(tmp_path, sim_episodes):
    (tmp_path / "ds").mkdir()
    with pytest.raises(FileExistsError):
        write_pusht_dataset(sim_episodes, "local/sim", tmp_path / "ds")


def test_failed_write_leaves_nothing(tmp_path, sim_episodes):
    bad = [np.zeros(3)] * len(sim_episodes)  # wrong length: frame lookup fails mid-write
    with pytest.raises(IndexError):
        write_pusht_dataset(sim_episodes, "local/sim", tmp_path / "ds", extra_frame_features={"q": bad})
    assert list(tmp_path.iterdir()) == []


def test_import_real_episodes(pusht_zarr, tmp_path):
    ds = import_zarr(pusht_zarr, "local/pusht", tmp_path / "ds", episodes=[0, 5])
    ref = read_zarr_episodes(pusht_zarr, episodes=[0, 5])
    assert ds.num_episodes == 2 and ds.num_frames == sum(len(e.states) for e in ref)
    item = ds[0]
    np.testing.assert_allclose(item["observation.state"].numpy(), ref[0].states[0, :2])
    np.testing.assert_allclose(item["simulator.state"].numpy(), ref[0].states[0])
    back = read_dataset_episodes(tmp_path / "ds", "local/pusht")
    np.testing.assert_array_equal(back[1].states, ref[1].states)


# meta/info.json of the hub's lerobot/pusht (v3.0): frame features besides LeRobot's own index columns.
HUB_PUSHT_FEATURES = {
    "observation.image": ([96, 96, 3], ["height", "width", "channel"]),
    "observation.state": ([2], {"motors": ["motor_0", "motor_1"]}),
    "action": ([2], {"motors": ["motor_0", "motor_1"]}),
    "next.reward": ([1], None),
    "next.done": ([1], None),
    "next.success": ([1], None),
}
INDEX_COLUMNS = {"timestamp", "frame_index", "episode_index", "index", "task_index"}


def _info_features(root) -> dict:
    return json.loads((root / "meta" / "info.json").read_text())["features"]


@pytest.mark.parametrize("schema", ["image", "video"])
def test_image_schemas_are_the_hubs_pusht_image_and_pusht(schema, tmp_path):
    episodes = simulate_episodes(2, 6, seed=0, images=True)
    ds = write_pusht_dataset(episodes, "local/img", tmp_path / "ds", schema=schema)
    features = _info_features(tmp_path / "ds")
    assert set(features) == set(HUB_PUSHT_FEATURES) | INDEX_COLUMNS
    for name, (shape, names) in HUB_PUSHT_FEATURES.items():
        assert (features[name]["shape"], features[name]["names"]) == (shape, names), name
    assert features["observation.image"]["dtype"] == schema
    if schema == "image":  # decoding video needs FFmpeg or pyav at load time: checked in the real-data test
        np.testing.assert_allclose(ds[7]["observation.image"].permute(1, 2, 0).numpy() * 255,
                                   episodes[1].images[1], atol=1)  # fmt: skip
    with pytest.raises(ValueError, match="carry none"):
        write_pusht_dataset(simulate_episodes(1, 3, seed=0), "local/img", tmp_path / "other", schema=schema)


def test_import_cli_video_needs_images(tmp_path, monkeypatch):
    from lerobot_contrastive.cli.import_zarr import main

    argv = [
        "lerobot-contrastive-import",
        "--zarr_path=x.zarr",
        "--repo_id=local/x",
        f"--root={tmp_path}/x",
        "--video=true",
    ]
    monkeypatch.setattr("sys.argv", argv)
    with pytest.raises(ValueError, match="--video=true .* needs --images=true"):
        main()


@pytest.mark.parametrize("schema", ["image", "video"])
def test_import_real_episodes_with_images(pusht_zarr, tmp_path, schema):
    import_zarr(pusht_zarr, "local/pusht_img", tmp_path / "ds", episodes=[0], schema=schema)
    ds = LeRobotDataset("local/pusht_img", root=tmp_path / "ds", video_backend="pyav")
    raw = zarr.open_group(str(pusht_zarr), mode="r", zarr_format=2)["data/img"][0]
    img = ds[0]["observation.image"]  # (3, 96, 96) float in [0, 1]
    assert tuple(img.shape) == (3, 96, 96)
    error = np.abs(img.permute(1, 2, 0).numpy() * 255 - raw)
    assert error.max() <= 1 if schema == "image" else error.mean() < 2  # PNG is exact; AV1 is lossy
    assert "observation.environment_state" not in ds.meta.features and "simulator.state" not in ds.meta.features


def test_read_zarr_errors(pusht_zarr, tmp_path):
    with pytest.raises(IndexError, match="out of range"):
        read_zarr_episodes(pusht_zarr, episodes=[999])
    broken = tmp_path / "broken.zarr"
    shutil.copytree(pusht_zarr / "meta", broken / "meta")
    shutil.copy(pusht_zarr / ".zgroup", broken / ".zgroup")
    with pytest.raises(KeyError, match="data/state"):
        read_zarr_episodes(broken)


def test_nan_state_names_episode(tmp_path):
    path = tmp_path / "nan.zarr"
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    state = np.zeros((6, 5), np.float32)
    state[4, 2] = np.nan
    root.create_array("data/state", data=state)
    root.create_array("data/action", data=np.zeros((6, 2), np.float32))
    root.create_array("meta/episode_ends", data=np.array([3, 6]))
    assert len(read_zarr_episodes(path, episodes=[0])) == 1
    with pytest.raises(ValueError, match="episode 1"):
        read_zarr_episodes(path)
