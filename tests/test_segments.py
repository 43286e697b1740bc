"""Segment labels: action jerk, its surprise among good frames, the strongest stretch, and the annotator's
per-frame labels on a dataset whose bad demos are good until a noise window."""

import os

import numpy as np
import pandas as pd
import pytest

from lerobot_contrastive.annotation.annotate import annotate_dataset
from lerobot_contrastive.annotation.corruption import corrupt
from lerobot_contrastive.annotation.label_checks import check_quality_record
from lerobot_contrastive.annotation.segments import action_jerk, departures, strongest_stretch, surprise
from lerobot_contrastive.data.parquet_columns import read_columns
from lerobot_contrastive.data.simulated import simulate_episodes
from lerobot_contrastive.data.zarr_import import read_zarr_episodes, write_pusht_dataset
from tests.processes import run_command


def test_jerk_is_the_second_difference_within_each_episode():
    actions = np.array([[0, 0], [1, 0], [3, 0], [6, 0], [0, 0], [0, 0], [4, 3]], dtype=float)
    jerk = action_jerk(np.array([0, 0, 0, 0, 1, 1, 1]), actions)
    np.testing.assert_allclose(jerk, [0, 1, 1, 0, 0, 5, 0])  # 0 at each episode's ends, never across them


def test_surprise_is_minus_log_tail_share_with_a_pseudo_count():
    ref = np.arange(9.0)  # 9 reference values
    np.testing.assert_allclose(surprise(np.array([-1.0, 0.0, 8.0, 100.0]), ref),
                               [0.0, 0.0, np.log(10 / 2), np.log(10)])  # fmt: skip
    with pytest.raises(ValueError, match="needs reference values"):
        surprise(np.ones(2), np.array([]))


def test_strongest_stretch_is_the_max_subarray():
    assert strongest_stretch(np.array([-1.0, 2.0, -0.5, 3.0, -5.0, 4.0])) == (1, 4, 4.5)
    assert strongest_stretch(np.array([-3.0, -1.0, -2.0])) == (1, 2, -1.0)


def _smooth(n, rng):
    t = np.arange(n)[:, None]
    return 200 + 40 * np.sin(t / 9.0 + rng.uniform(0, 6, 2)) + rng.normal(0, 0.3, (n, 2))


def test_departure_starts_margin_frames_before_the_noise_and_runs_to_the_end():
    rng = np.random.default_rng(0)
    episodes = [_smooth(80, rng) for _ in range(6)]
    episodes[4][50:60] += rng.normal(0, 15, (10, 2))  # a jerky window in a bad demo
    episodes[5] = 200 + 40 * np.sin(np.arange(80)[:, None] / 9.0 + [0.0, 1.0])  # bad, and smoother than the good
    index = np.repeat(np.arange(6), 80)
    bad = np.isin(index, [4, 5])
    found = departures(index, np.concatenate(episodes), bad, margin=3)
    # Frame 49's jerk already holds the noise of frame 50: the stretch starts there, the margin 3 frames before.
    np.testing.assert_array_equal(found.start, [-1, -1, -1, -1, 46, 0])
    labels = found.bad.reshape(6, 80)
    assert not labels[:4].any() and not labels[4, :46].any() and labels[4, 46:].all() and labels[5].all()
    assert found.evidence[4] > 20 and found.evidence[5] <= found.threshold  # nothing to locate: bad as a whole


@pytest.mark.parametrize(("kwargs", "match"), [({"offset": -1.0}, "must be >= 0"), ({"margin": -2}, "must be >= 0")])
def test_bad_parameters_and_no_good_demo_are_errors(kwargs, match):
    index, actions = np.zeros(5, int), np.zeros((5, 2))
    with pytest.raises(ValueError, match=match):
        departures(index, actions, np.zeros(5, bool), **kwargs)
    with pytest.raises(ValueError, match="every demonstration is bad"):
        departures(index, actions, np.ones(5, bool))


def _annotate_with_segments(episodes, frames, root, **kwargs):
    write_pusht_dataset(episodes, "local/win", root / "win",
                        extra_frame_features={"quality.corrupted": [f[:, None] for f in frames]})  # fmt: skip
    result = annotate_dataset("local/win", root / "win", "local/seg", root / "seg", segments=True, **kwargs)
    columns = read_columns(root / "seg", ["episode_index", "quality.label", "quality.score"])
    assert "quality.label" not in read_columns(root / "win", ["quality.label"])  # the input is left as it was
    labels = [columns["quality.label"][columns["episode_index"] == e].reshape(-1) for e in range(len(episodes))]
    return result.episodes.set_index("episode_index"), labels, columns


def test_annotator_writes_a_good_prefix_then_the_departure_per_frame(tmp_path):
    clean = simulate_episodes(8, 60, seed=4)
    made = corrupt(clean, p=None, seed=1, keep_intact=4, sigma=80.0, window=15)
    table, labels, columns = _annotate_with_segments(made.episodes, made.frames, tmp_path, k=1.0)
    assert (table["label"] == 0).any()
    for e, label in enumerate(labels):
        start = table.loc[e, "departure_start"]
        if table.loc[e, "label"] == 1:
            assert start == -1 and label.all() and not table.loc[e, "departure_located"]
        else:
            assert (label[:start] == 1).all() and (label[start:] == 0).all() and start < len(label)
    assert len(np.unique(columns["quality.score"])) > 1  # the scores stay per demonstration
    check_quality_record(tmp_path / "seg")  # training accepts the record


def test_annotator_finds_where_the_noise_begins_in_real_demos(pusht_zarr, tmp_path):
    made = corrupt(read_zarr_episodes(pusht_zarr, range(24)), p=None, seed=1, keep_intact=16, window=30)
    table, labels, _ = _annotate_with_segments(made.episodes, made.frames, tmp_path, segment_margin=0)
    located = [e for e, w in enumerate(made.windows) if w is not None and table.loc[e, "label"] == 0]
    assert len(located) >= 5
    for e in located:
        assert table.loc[e, "departure_located"]
        assert abs(table.loc[e, "departure_start"] - made.windows[e][0]) <= 1  # where the noise begins
        assert labels[e][: made.windows[e][0] - 1].all() and not labels[e][made.windows[e][1] :].any()
    # Training accepts the record: a bad demo whose frames are mostly good up to a late departure is still bad by
    # its frames (one bad frame makes a bad demo), as the record says.
    assert any(labels[e].mean() >= 0.5 for e in located)
    check_quality_record(tmp_path / "seg")


@pytest.mark.slow
def test_annotate_cli_segments_flag(tmp_path, script_server):
    made = corrupt(simulate_episodes(6, 50, seed=4), p=None, seed=1, keep_intact=3, sigma=80.0, window=15)
    write_pusht_dataset(made.episodes, "local/win", tmp_path / "win")
    proc = run_command([str(script_server.bin / "lerobot-contrastive-annotate"), "--repo_id=local/win", f"--root={tmp_path / 'win'}",
                        "--new_repo_id=local/seg", f"--new_root={tmp_path / 'seg'}", "--k=1", "--segments=true",
                        "--segment_margin=3"], 120, env=dict(os.environ, HF_HUB_OFFLINE="1"))  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "segments:" in proc.stdout
    table = pd.read_parquet(tmp_path / "seg" / "meta" / "quality" / "episodes.parquet")
    assert (table.loc[table["label"] == 1, "departure_start"] == -1).all()
    assert (table.loc[table["label"] == 0, "departure_start"] >= 0).all()
    bad = run_command([str(script_server.bin / "lerobot-contrastive-annotate"), "--repo_id=local/win", f"--root={tmp_path / 'win'}",
                       f"--new_root={tmp_path / 'x'}", "--segment_margin=-1"], 120)  # fmt: skip
    assert bad.returncode != 0 and "segment_margin" in bad.stderr and not (tmp_path / "x").exists()
