"""Consensus score formula, threshold rules and statistics, normalisation and bad input."""

import numpy as np
import pytest

from lerobot_contrastive.pusht import GOAL_POSE, block_keypoints
from lerobot_contrastive.annotation.scoring import (
    STATISTICS,
    location_scale,
    normalise,
    score_episodes,
    score_from_poses,
    threshold,
)

ROBUST = ("top_cluster", "clipped", "median_mad", "mixture")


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
    lower = threshold(scores, k=1.0, statistic="mean_std")
    assert lower.mu == pytest.approx(3.0) and lower.sigma == pytest.approx(np.sqrt(2))
    assert lower.good.tolist() == [False, True, True, True, True]
    upper = threshold(scores, k=1.0, rule="paper_upper", statistic="mean_std")
    assert upper.good.tolist() == [False, False, False, False, True]
    assert upper.threshold == pytest.approx(3 + np.sqrt(2))
    assert threshold(scores, k=1.6, statistic="mean_std").good.all()  # mu - 1.6 sigma < 1
    mad = location_scale(scores, "median_mad")  # median 3, MAD 1
    assert mad == pytest.approx((3.0, 1.4826))


def _clean_plus_bad(n_good: int, n_bad: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Scores like the real demos (N(1.83, 0.03)) plus bad ones spread over 1.2-1.6; (values, is_bad)."""
    rng = np.random.default_rng(seed)
    values = np.r_[rng.normal(1.83, 0.03, n_good), rng.uniform(1.2, 1.6, n_bad)]
    return values, np.r_[np.zeros(n_good, bool), np.ones(n_bad, bool)]


@pytest.mark.parametrize("statistic", ROBUST)
def test_robust_statistics_find_every_outlier_that_mean_std_misses(statistic):
    values, bad = _clean_plus_bad(140, 60)  # 30 % bad inflate sigma: mu - 1.6 sigma falls below most of them
    paper = threshold(values, k=1.6, statistic="mean_std")
    assert (~paper.good & bad).sum() < 0.5 * bad.sum()
    robust = threshold(values, k=3.0, statistic=statistic)
    np.testing.assert_array_equal(~robust.good, bad)
    assert robust.sigma < 0.4 * paper.sigma


@pytest.mark.parametrize("statistic", STATISTICS)
def test_each_statistic_on_clean_gaussian_scores_is_close_to_mean_std(statistic):
    values, _ = _clean_plus_bad(300, 0, seed=1)
    mu, sigma = location_scale(values, statistic)
    assert mu == pytest.approx(values.mean(), abs=0.1 * values.std())
    assert sigma == pytest.approx(values.std(), rel=0.15)
    assert threshold(values, k=3.0, statistic=statistic).good.mean() > 0.98


@pytest.mark.parametrize("statistic", STATISTICS)
@pytest.mark.parametrize("rule", ["lower_outliers", "paper_upper"])
def test_all_equal_scores_label_every_demo_good(statistic, rule):
    with pytest.warns(UserWarning, match="all values are equal"):
        thr = threshold(np.full(7, 1.8), rule=rule, statistic=statistic)
    assert thr.good.all() and thr.sigma == 0.0 and thr.mu == pytest.approx(1.8)


def test_half_bad_only_the_mixture_separates():
    values, bad = _clean_plus_bad(50, 50, seed=2)
    mixture = threshold(values, k=3.0, statistic="mixture")
    np.testing.assert_array_equal(~mixture.good, bad)
    assert mixture.mu == pytest.approx(1.83, abs=0.01)
    # Documented limit: median / MAD breaks down at 50 % outliers, so its threshold falls below the bad half.
    for statistic in ("clipped", "median_mad", "mean_std"):
        assert (~threshold(values, k=3.0, statistic=statistic).good).sum() < 0.2 * bad.sum()


@pytest.mark.parametrize("n_good", [10, 20, 40, 80])
def test_the_default_finds_a_bad_majority_that_centres_from_the_median_label_good(n_good):
    # Few good demos among many bad ones: the median is a bad demo's, so median-based centres describe the bad.
    values, bad = _clean_plus_bad(n_good, 206 - n_good, seed=n_good)
    labels = threshold(values)
    caught = (~labels.good & bad).sum()
    assert caught / bad.sum() >= 0.9 and caught / (~labels.good).sum() >= 0.9
    assert labels.mu == pytest.approx(1.83, abs=0.02)
    for statistic in ("clipped", "median_mad"):  # the documented limit of the good-majority statistics
        assert (~threshold(values, statistic=statistic).good & bad).sum() < 0.5 * bad.sum()


@pytest.mark.parametrize("n", [2, 3, 8])
def test_top_cluster_on_a_few_demos_starts_from_all_of_them_as_clipped_does(n):
    values = np.linspace(1.2, 1.9, n)
    top, clipped = threshold(values), threshold(values, statistic="clipped")
    assert (top.mu, top.sigma) == pytest.approx((clipped.mu, clipped.sigma)) and np.array_equal(top.good, clipped.good)


def test_zero_mad_with_an_outlier_labels_it_bad():
    values = np.array([1.8, 1.8, 1.8, 1.8, 1.8, 1.2])
    for statistic in ("clipped", "median_mad"):
        thr = threshold(values, statistic=statistic)
        assert thr.sigma == 0.0 and thr.good.tolist() == [True] * 5 + [False]


def test_normalise():
    np.testing.assert_allclose(normalise(np.array([1.0, 3.0, 2.0])), [0.0, 1.0, 0.5])
    np.testing.assert_array_equal(normalise(np.array([4.0, 4.0])), [1.0, 1.0])


def test_bad_k_statistic_and_no_good():
    with pytest.raises(ValueError, match="k must be > 0"):
        threshold(np.arange(3.0), k=0)
    with pytest.raises(
        ValueError, match=r"statistic must be one of \('top_cluster', 'clipped', 'median_mad', 'mixture', 'mean_std'\)"
    ):
        threshold(np.arange(3.0), statistic="mad")
    with pytest.raises(ValueError, match="try k <="):
        threshold(np.array([1.0, 1.0, 2.0]), k=3.0, rule="paper_upper", statistic="mean_std")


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
