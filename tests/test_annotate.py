"""annotate_dataset / lerobot-contrastive-annotate end to end on real episodes; corrupt-then-annotate."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_contrastive.annotation import annotate as annotate_module
from lerobot_contrastive.annotation.annotate import OLD_DEFAULTS, annotate_dataset, annotate_frames
from lerobot_contrastive.annotation.corruption import corrupt
from lerobot_contrastive.annotation.processor_step import ConsensusAnnotationStep
from lerobot_contrastive.data.parquet_columns import read_columns
from lerobot_contrastive.data.zarr_import import import_zarr, read_zarr_episodes

CLI = Path(sys.executable).parent / "lerobot-contrastive-annotate"


@pytest.fixture(scope="module")
def small_dataset(pusht_zarr, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("src") / "pusht6"
    import_zarr(pusht_zarr, "test/pusht6", root, episodes=list(range(6)))
    return root


def test_cli_end_to_end(small_dataset, tmp_path, script_server):
    out = tmp_path / "annotated"
    proc = subprocess.run(
        [
            str(script_server.bin / CLI.name),
            "--repo_id=test/pusht6",
            f"--root={small_dataset}",
            "--new_repo_id=test/pusht6_ann",
            f"--new_root={out}",
            "--k=1.0",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    table = pd.read_parquet(out / "meta/quality/episodes.parquet")
    good = json.loads((out / "meta/quality/good_episodes.json").read_text())
    assert good == table.loc[table["label"] == 1, "episode_index"].tolist() and 0 < len(good) <= 6
    assert f"--dataset.episodes=[{','.join(map(str, good))}]" in proc.stdout
    assert "good:" in (out / "meta/quality/summary.txt").read_text()
    assert (out / "meta/quality/histogram.png").stat().st_size > 1000
    ds = LeRobotDataset("test/pusht6_ann", root=out)
    for name in ("quality.label", "quality.score", "quality.strength"):
        assert ds.meta.features[name]["dtype"] == "float32" and tuple(ds.meta.features[name]["shape"]) == (1,)
    frames = read_columns(out, ["episode_index", "quality.label", "quality.score"])
    expected = table.set_index("episode_index").loc[frames["episode_index"]]
    np.testing.assert_array_equal(frames["quality.label"], expected["label"].to_numpy(np.float32))
    np.testing.assert_allclose(frames["quality.score"], expected["score_norm"], rtol=1e-6)
    assert not any(k.startswith("quality.") for k in LeRobotDataset("test/pusht6", root=small_dataset).meta.features)
    step = ConsensusAnnotationStep.from_dataset_root(out)
    assert step.state_dict()["index"].numel() == ds.num_frames


def test_refuses_in_place_and_existing_output(small_dataset, tmp_path):
    with pytest.raises(ValueError, match="in place"):
        annotate_dataset("test/pusht6", small_dataset, new_root=small_dataset)
    (tmp_path / "taken").mkdir()
    with pytest.raises(FileExistsError):
        annotate_dataset("test/pusht6", small_dataset, new_root=tmp_path / "taken")


def test_interrupted_run_leaves_nothing(small_dataset, tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(annotate_module, "_write_reports", boom)
    with pytest.raises(KeyboardInterrupt):
        annotate_dataset("test/pusht6", small_dataset, new_root=tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_corrupt_then_annotate_catches_ruined_episode(pusht_zarr):
    episodes = read_zarr_episodes(pusht_zarr, episodes=list(range(12)))
    made = corrupt(episodes[3:4], p=1.0, seed=0, sigma=80.0)
    ruined, flags = made.episodes, made.corrupted
    assert flags.all()
    episodes[3] = ruined[0]
    states = np.concatenate([ep.states for ep in episodes]).astype(np.float64)
    frames = {
        "episode_index": np.repeat(np.arange(12), [len(ep.states) for ep in episodes]),
        "simulator.state": states,
        "observation.state": states[:, :2],
    }
    table, thr = annotate_frames(frames)
    assert table["score"].idxmin() == 3
    assert table["label"].tolist() == [1, 1, 1, 0] + [1] * 8
    assert thr.statistic == "top_cluster" and thr.k == 3.0
    old, old_thr = annotate_frames(frames, **OLD_DEFAULTS)
    assert (old_thr.statistic, old_thr.k) == ("mean_std", 1.6)
    assert old["label"].tolist() == [1, 1, 1, 0] + [1] * 8
