"""Consensus score formula, threshold rules, normalisation and bad input."""

import numpy as np
import pytest

from lerobot_contrastive.annotation.pusht import GOAL_POSE, block_keypoints
from lerobot_contrastive.annotation.scoring import normalise, score_episodes, score_from_poses, threshold


def test_goal_pose_scores_two_and_angle_wraps():
    poses = np.array([GOAL_POSE, GOAL_POSE + [0, 0, np.radians(190)], GOAL_POSE + [0, 0, 2 * np.pi]])
    coverage, alignment, score = score_from_poses(poses)
    assert coverage[0] == pytest.approx(1.0, abs=1e-6)
    assert alignment[0] == pytest.approx(0.0, abs=1e-9)
    assert score[0] == pytest.approx(2.0, abs=1e-6)
    assert alignment[1] == pytest.approx(170.0)  # 190 deg wraps to 170
    assert score[2] == pytest.approx(2.0, abs=1e-6)  # a full turn is the goal


def _frames(poses_per_episode):
    """Per-frame columns from a list of (T, 3) block pose arrays (agent at the origin)."""
    poses = np.concatenate(poses_per_episode)
    ep = np.repeat(np.arange(len(poses_per_episode)), [len(p) for p in poses_per_episode])
    return {"episode_index": ep, "simulator.state": np.column_stack([np.zeros((len(poses), 2)), poses])}


def test_last_and_best_frame_and_keypoint_source_agree():
    off = GOAL_POSE + [60.0, 0.0, 0.5]
    frames = _frames([np.stack([GOAL_POSE, off]), np.stack([off, off])])
    last = score_episodes(frames)
    best = score_episodes(frames, frame="best")
    assert last.score[0] < 1.9 and best.score[0] == pytest.approx(2.0, abs=1e-6)
    assert best.score[1] == pytest.approx(last.score[1])
    kp = {
        "episode_index": frames["episode_index"],
        "observation.environment_state": block_keypoints(frames["simulator.state"][:, 2:]).reshape(-1, 16),
    }
    from_kp = score_episodes(kp)
    assert from_kp.source == "observation.environment_state"
    np.testing.assert_allclose(from_kp.score, last.score, atol=1e-6)


def test_threshold_rules_on_known_scores():
    scores = np.array([1.0, 2.0, 3.0, 4.0, 5.0])  # mu 3, sigma sqrt(2)
    lower = threshold(scores, k=1.0)
    assert lower.mu == pytest.approx(3.0) and lower.sigma == pytest.approx(np.sqrt(2))
    assert lower.good.tolist() == [False, True, True, True, True]
    upper = threshold(scores, k=1.0, rule="paper_upper")
    assert upper.good.tolist() == [False, False, False, False, True]
    assert upper.threshold == pytest.approx(3 + np.sqrt(2))
    assert threshold(scores).good.all()  # k = 1.6: mu - 1.6 sigma < 1


def test_normalise():
    np.testing.assert_allclose(normalise(np.array([1.0, 3.0, 2.0])), [0.0, 1.0, 0.5])
    np.testing.assert_array_equal(normalise(np.array([4.0, 4.0])), [1.0, 1.0])


def test_bad_k_no_good_and_constant_scores():
    with pytest.raises(ValueError, match="k must be > 0"):
        threshold(np.arange(3.0), k=0)
    with pytest.raises(ValueError, match="try k <="):
        threshold(np.array([1.0, 1.0, 2.0]), k=3.0, rule="paper_upper")
    with pytest.warns(UserWarning, match="sigma = 0"):
        assert threshold(np.full(4, 1.5), rule="paper_upper").good.all()


def test_missing_features_nan_and_reward_fallback():
    with pytest.raises(KeyError, match="simulator.state.*observation.environment_state.*next.reward"):
        score_episodes({"episode_index": np.zeros(3)})
    frames = _frames([np.stack([GOAL_POSE] * 2), np.stack([GOAL_POSE, GOAL_POSE * np.nan])])
    with pytest.raises(ValueError, match=r"episode\(s\) \[1\]"):
        score_episodes(frames)
    reward = {"episode_index": np.array([0, 0, 1]), "next.reward": np.array([0.2, 0.5, 1.0])}
    with pytest.warns(UserWarning, match="alignment is unavailable"):
        s = score_episodes(reward)
    np.testing.assert_allclose(s.coverage, [0.5 * 0.95, 0.95])
    assert np.isnan(s.alignment_deg).all()
