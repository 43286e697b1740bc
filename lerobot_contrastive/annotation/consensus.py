"""Trajectory consensus (paper 3.3): demonstrations far from their neighbours and from the good centroid are weak.

Each demonstration is embedded as the final ``tail`` of its trajectory (normalised time 1 - tail .. 1)
resampled to a fixed number of time points: block pose (x / 512, y / 512, cos angle, sin angle) and agent
path (x / 512, y / 512), i.e. (E, length * 6), all features in comparable units of the 512 px table. The
start of a trajectory is set by its start state, not by its quality, so comparing whole trajectories mostly
measures how far apart two demos started; the default tail of 1/3 compares how they end (measured in
``benchmarks/label_quality.py``). Its consensus distance is the mean of two distances, each divided by its
median over the dataset so neither dominates:

- the mean Euclidean distance to its ``n_neighbors`` nearest other demonstrations (local consensus), counting
  no neighbour that starts from (nearly) the same state: a corrupted copy of a demonstration shares its
  twin's start and would otherwise find that twin as a close, agreeing neighbour;
- the distance to the centroid of the good demonstrations, weighted by their normalised score.

``strength = exp(-distance / 2)``: 1 at zero distance, ~0.61 for a median demonstration, falling towards 0
for outliers.
"""

from dataclasses import dataclass

import numpy as np
from sklearn.metrics import pairwise_distances

TABLE_PX = 512.0
DEFAULT_LENGTH = 32
DEFAULT_NEIGHBORS = 5
DEFAULT_TAIL = 1 / 3
SAME_START_TOL = 2e-3  # start states closer than this (embedding units: 1 px = 1/512) count as the same


@dataclass(frozen=True)
class Consensus:
    """Per-demonstration consensus, arrays (E,): raw distances, combined distance, strength in (0, 1]."""

    knn_distance: np.ndarray
    centroid_distance: np.ndarray
    distance: np.ndarray
    strength: np.ndarray


def embed_trajectories(
    episode_index: np.ndarray,
    block_pose: np.ndarray | None,
    agent_xy: np.ndarray,
    length: int = DEFAULT_LENGTH,
    tail: float = 1.0,
) -> np.ndarray:
    """Fixed-length trajectory embeddings.

    Args:
        episode_index: (N,) episode of each frame; an episode's frames are contiguous and in time order.
        block_pose: (N, 3) block x, y (px), angle (rad), or None (agent path only).
        agent_xy: (N, 2) agent position (px).
        length: time points per trajectory (linear interpolation over normalised time).
        tail: fraction in (0, 1] of each trajectory embedded, its end (normalised time 1 - tail .. 1);
            ``tail=1, length=1`` gives the start states.

    Returns:
        (E, length * D) with D = 6 (or 2 without block pose), episodes in order of first appearance.
    """
    if not 0 < tail <= 1:
        raise ValueError(f"tail must be in (0, 1], got {tail}")
    if length < 1:
        raise ValueError(f"length must be >= 1, got {length}")
    columns = [np.asarray(agent_xy, dtype=np.float64) / TABLE_PX]
    if block_pose is not None:
        pose = np.asarray(block_pose, dtype=np.float64)
        columns.append(np.column_stack([pose[:, :2] / TABLE_PX, np.cos(pose[:, 2]), np.sin(pose[:, 2])]))
    features = np.concatenate(columns, axis=1)
    episode_index = np.asarray(episode_index).reshape(-1)
    _, starts = np.unique(episode_index, return_index=True)
    starts = np.sort(starts)
    ends = np.append(starts[1:], len(episode_index))
    grid = np.linspace(1.0 - tail, 1.0, length) if length > 1 else np.zeros(1)
    out = np.empty((len(starts), length, features.shape[1]))
    for e, (s, t) in enumerate(zip(starts, ends, strict=True)):
        # Resample each episode to `length` points; a 1-frame episode is held constant.
        time = np.linspace(0.0, 1.0, t - s) if t - s > 1 else np.zeros(1)
        for d in range(features.shape[1]):
            out[e, :, d] = np.interp(grid, time, features[s:t, d])
    return out.reshape(len(starts), -1)


def consensus(
    embedding: np.ndarray,
    good: np.ndarray,
    weights: np.ndarray,
    n_neighbors: int = DEFAULT_NEIGHBORS,
    start: np.ndarray | None = None,
) -> Consensus:
    """Consensus of (E, F) embeddings given the score-good mask (E,) and centroid weights (E,) >= 0.

    ``start`` (E, S): start states (``embed_trajectories(..., length=1)``); neighbours within
    ``SAME_START_TOL`` of a demonstration's start are not counted, unless fewer than ``n_neighbors``
    demonstrations would be left (e.g. a task that always starts from one state). None counts every other
    demonstration.
    """
    n = len(embedding)
    if n < 2:
        raise ValueError(f"trajectory consensus needs at least 2 demonstrations, got {n}")
    if n_neighbors < 1:
        raise ValueError(f"n_neighbors must be >= 1, got {n_neighbors}")
    k = min(n_neighbors, n - 1)
    # All E x E distances rather than a NearestNeighbors query: the neighbour set differs per demonstration
    # (same-start demos excluded), and the matrix is small at dataset sizes (2060 demos: 34 MB).
    dist = pairwise_distances(embedding)
    excluded = np.eye(n, dtype=bool)
    if start is not None:
        same = pairwise_distances(start) < SAME_START_TOL
        enough = (~same).sum(axis=1) >= k
        excluded |= same & enough[:, None]
    knn = np.sort(np.where(excluded, np.inf, dist), axis=1)[:, :k].mean(axis=1)
    w = np.where(good, np.asarray(weights, dtype=np.float64), 0.0)
    if w.sum() <= 0:  # every good demo has normalised score 0 (e.g. all equal): unweighted good centroid
        w = good.astype(np.float64)
    centroid = (embedding * w[:, None]).sum(axis=0) / w.sum()
    cent = np.linalg.norm(embedding - centroid, axis=1)
    distance = 0.5 * (_by_median(knn) + _by_median(cent))
    return Consensus(knn, cent, distance, np.exp(-distance / 2.0))


def _by_median(x: np.ndarray) -> np.ndarray:
    median = np.median(x)
    return x / median if median > 0 else np.zeros_like(x)
