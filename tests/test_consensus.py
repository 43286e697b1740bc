"""Trajectory consensus: embeddings and strength falling for an outlier trajectory."""

import numpy as np
import pytest

from lerobot_contrastive.annotation.annotate import annotate_frames
from lerobot_contrastive.annotation.consensus import consensus, embed_trajectories
from lerobot_contrastive.pusht import GOAL_POSE


def _similar_demos(n=12, outlier=True, seed=0):
    """Agent paths (T, 2) from (100, 100) towards the goal with small jitter; the last one loops far away."""
    rng = np.random.default_rng(seed)
    frames = {"episode_index": [], "simulator.state": [], "observation.state": []}
    for e in range(n):
        t = np.linspace(0, 1, 40 + 5 * e)[:, None]  # different lengths: resampling must align them
        agent = (1 - t) * [100, 100] + t * [256, 256] + rng.normal(0, 2, (len(t), 2))
        if outlier and e == n - 1:
            agent = agent + np.sin(np.pi * t) * [250, -80]
        block = np.tile(GOAL_POSE, (len(t), 1)) + rng.normal(0, 1, (len(t), 3)) * [1, 1, 0.01]
        frames["episode_index"].append(np.full(len(t), e))
        frames["observation.state"].append(agent)
        frames["simulator.state"].append(np.column_stack([agent, block]))
    return {k: np.concatenate(v) for k, v in frames.items()}


def test_embedding_shape_and_time_normalisation():
    frames = _similar_demos(outlier=False)
    emb = embed_trajectories(frames["episode_index"], frames["simulator.state"][:, 2:], frames["observation.state"], 16)
    assert emb.shape == (12, 16 * 6)
    first = emb.reshape(12, 16, 6)
    np.testing.assert_allclose(first[:, 0, :2], 100 / 512, atol=0.02)  # all start at (100, 100)
    np.testing.assert_allclose(first[:, -1, :2], 256 / 512, atol=0.02)  # and end at the goal


def test_strength_falls_for_outlier_and_consensus_mode_labels_it_bad():
    frames = _similar_demos()
    emb = embed_trajectories(frames["episode_index"], frames["simulator.state"][:, 2:], frames["observation.state"])
    c = consensus(emb, good=np.ones(12, bool), weights=np.ones(12))
    assert np.argmin(c.strength) == 11
    assert c.strength[11] < 0.5 * np.median(c.strength[:11])
    assert ((c.strength > 0) & (c.strength <= 1)).all()
    table, _ = annotate_frames(frames, mode="consensus")
    assert table["label"].tolist() == [1] * 11 + [0]
    clean, _ = annotate_frames(_similar_demos(outlier=False), mode="consensus", k=2.5)
    assert clean["label"].all()


def _twin_demos(n=12, seed=0):
    """n demos from distinct starts converging on the goal, plus (last) a copy of demo 0 from the same start
    that follows it for two thirds of the time and then drifts 60 px off: a corrupted twin."""
    rng = np.random.default_rng(seed)
    starts = rng.uniform(60, 450, (n, 2))
    frames = {"episode_index": [], "simulator.state": [], "observation.state": []}
    t = np.linspace(0, 1, 60)[:, None]
    for e in range(n + 1):
        agent = (1 - t) * starts[e % n] + t * [256, 256] + rng.normal(0, 1, (len(t), 2))
        if e == n:
            agent = agent + np.clip(3 * t - 2, 0, 1) * [60, 0]
        block = np.column_stack([agent + [0, 30], np.full(len(t), GOAL_POSE[2])])
        frames["episode_index"].append(np.full(len(t), e))
        frames["observation.state"].append(agent)
        frames["simulator.state"].append(np.column_stack([agent, block]))
    return {k: np.concatenate(v) for k, v in frames.items()}


def test_corrupted_twin_is_caught_only_with_tail_and_same_start_exclusion():
    frames = _twin_demos()
    args = (frames["episode_index"], frames["simulator.state"][:, 2:], frames["observation.state"])
    start = embed_trajectories(*args, length=1)
    good, weights = np.ones(13, bool), np.ones(13)
    old = consensus(embed_trajectories(*args, tail=1.0), good, weights, n_neighbors=1)
    new = consensus(embed_trajectories(*args, tail=1 / 3), good, weights, n_neighbors=1, start=start)
    # Whole trajectories, twins counted: the copy's nearest neighbour is its twin, and it is not the outlier.
    assert old.knn_distance[12] == pytest.approx(old.knn_distance[0]) and np.argmin(old.strength) != 12
    assert np.argmin(new.strength) == 12 and np.argmax(new.knn_distance) == 12
    # With the exclusion, demo 0 no longer finds its corrupted copy as its agreeing neighbour either.
    assert new.knn_distance[0] < new.knn_distance[12]


def test_tail_embedding_starts_later_and_same_start_falls_back():
    frames = _similar_demos(outlier=False)  # every demo starts at (100, 100)
    args = (frames["episode_index"], frames["simulator.state"][:, 2:], frames["observation.state"])
    tail = embed_trajectories(*args, length=8, tail=0.5).reshape(12, 8, 6)
    np.testing.assert_allclose(tail[:, 0, :2], 178 / 512, atol=0.02)  # halfway from (100, 100) to (256, 256)
    start = embed_trajectories(*args, length=1)
    assert start.shape == (12, 6)
    emb = embed_trajectories(*args)
    c = consensus(emb, np.ones(12, bool), np.ones(12), start=start)  # all same start: exclusion falls back
    np.testing.assert_allclose(c.knn_distance, consensus(emb, np.ones(12, bool), np.ones(12)).knn_distance)
    with pytest.raises(ValueError, match=r"tail must be in \(0, 1\]"):
        embed_trajectories(*args, tail=0.0)
    with pytest.raises(ValueError, match="n_neighbors must be >= 1"):
        consensus(emb, np.ones(12, bool), np.ones(12), n_neighbors=0)
