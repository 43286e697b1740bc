"""Trajectory consensus: embeddings and strength falling for an outlier trajectory."""

import numpy as np

from lerobot_contrastive.annotation.annotate import annotate_frames
from lerobot_contrastive.annotation.consensus import consensus, embed_trajectories
from lerobot_contrastive.annotation.pusht import GOAL_POSE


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
