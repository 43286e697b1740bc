"""Segment labels: where a bad-labelled demonstration departs from the good ones, so its other frames stay good.

Per frame t of an episode, the action's jerk j_t = |a[t+1] - 2 a[t] + a[t-1]| (px per step^2, 0 at both ends) and its
surprise against the good-labelled demonstrations' frames, s_t = -ln P_good(jerk >= j_t) (nats; the empirical
tail with one pseudo-count, so at most ln(F + 1) for F good frames; it averages 1 nat over good frames). The
departure of a bad demo is its stretch of largest total evidence sum(s_t - offset) (one max-subarray pass), and its
frames from `margin` before that stretch to the episode's end are bad. To the end: after a departure the block is
not where the demonstrator's later actions were meant for (on the real demos, after a held bias or OU noise in a
30-step window, 83-90 % of the later frames stay more than 5 px from the original, `benchmarks/segment_labels.py`). The default margin, 14 frames, is the policy's default chunk reach (horizon 16
minus 2 observation steps): a frame whose action chunk holds a departed action is bad too. A bad demo whose
strongest stretch is no stronger than a typical good demo's (the median over good demos of their own strongest
stretch) has nothing to locate, e.g. one stopped early with smooth actions: it stays bad as a whole.

Why jerk: a good human demonstration's mouse target moves smoothly at 10 Hz; OU noise adds steps of ~10 px per axis
every frame and a held bias jumps by ~30 px at each redraw. On the real demos, the next 8 actions of intact demos at
matching states (nearest frames in agent and block pose) vary too much across demonstrators to show the noise
(frame ROC-AUC 0.60-0.63, noised against intact frames), while the jerk surprise separates OU frames at 0.92; a
held bias shows only at its jumps (0.59), so many held-bias departures are not located.

Written by hand: change-point libraries (ruptures) fit a cost model to one signal's own segments; here the
evidence is each frame's rarity among other demonstrations' frames, and the search is a 10-line max-subarray.
"""

from dataclasses import dataclass

import numpy as np

DEFAULT_OFFSET = 2.0  # nats: frames rarer than e^-2 (13.5 % of good frames) add evidence, the others subtract it
DEFAULT_MARGIN = 14  # frames before the departure labelled bad: the policy's horizon 16 minus its 2 observations


@dataclass(frozen=True)
class Departures:
    """Per frame `bad` (N,) bool; per episode (in order of first appearance) `episode_index` (E,), `start` (E,)
    the first bad frame's offset in its episode (-1: a good demo), `evidence` (E,) nats of its strongest stretch
    (0 when negative); `threshold` (nats) the evidence a bad demo's stretch must exceed to be located."""

    bad: np.ndarray
    episode_index: np.ndarray
    start: np.ndarray
    evidence: np.ndarray
    threshold: float


def action_jerk(episode_index: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(N,) px / step^2: |a[t+1] - 2 a[t] + a[t-1]| of (N, D) actions within each episode; 0 at its first and last
    frame. Frames of an episode are contiguous and in time order."""
    actions = np.asarray(actions, dtype=np.float64)
    second = np.zeros(len(actions))
    second[1:-1] = np.linalg.norm(actions[2:] - 2 * actions[1:-1] + actions[:-2], axis=1)
    episode_index = np.asarray(episode_index).reshape(-1)
    same = np.zeros(len(actions), dtype=bool)
    same[1:-1] = (episode_index[2:] == episode_index[1:-1]) & (episode_index[:-2] == episode_index[1:-1])
    return np.where(same, second, 0.0)


def surprise(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """-ln of the share of `reference` values >= each value, with one pseudo-count: (N,) nats in [0, ln(R + 1)]."""
    reference = np.sort(np.asarray(reference, dtype=np.float64))
    if len(reference) == 0:
        raise ValueError("surprise needs reference values (frames of good demonstrations), got none")
    at_least = len(reference) - np.searchsorted(reference, values, side="left")
    return -np.log((at_least + 1.0) / (len(reference) + 1.0))


def strongest_stretch(evidence: np.ndarray) -> tuple[int, int, float]:
    """(start, stop, total) of the contiguous stretch with the largest sum of (T,) `evidence` (Kadane's
    max-subarray; the earliest on ties)."""
    if len(evidence) == 0:
        raise ValueError("strongest_stretch needs at least one frame")
    best, best_start, best_stop = -np.inf, 0, 1
    run, run_start = 0.0, 0
    for t, value in enumerate(evidence):
        if run <= 0:
            run, run_start = float(value), t
        else:
            run += float(value)
        if run > best:
            best, best_start, best_stop = run, run_start, t + 1
    return best_start, best_stop, best


def departures(
    episode_index: np.ndarray,
    actions: np.ndarray,
    bad: np.ndarray,
    offset: float = DEFAULT_OFFSET,
    margin: int = DEFAULT_MARGIN,
) -> Departures:
    """Segment labels of (N,) frames: `bad` (N,) bool is the demonstration label of each frame (constant per
    episode), `actions` (N, D) px. Only frames of bad demos can come out bad (see the module docstring)."""
    episode_index = np.asarray(episode_index).reshape(-1)
    bad = np.asarray(bad, dtype=bool).reshape(-1)
    if not len(episode_index) == len(actions) == len(bad):
        raise ValueError(f"frames disagree: {len(episode_index)} episode indices, {len(actions)} actions, "
                         f"{len(bad)} labels")  # fmt: skip
    if offset < 0 or margin < 0:
        raise ValueError(f"offset (nats) and margin (frames) must be >= 0, got {offset} and {margin}")
    if bad.all():
        raise ValueError("segment labels need good demonstrations to compare with; every demonstration is bad")
    jerk = action_jerk(episode_index, actions)
    score = surprise(jerk, jerk[~bad]) - offset
    episodes, first = np.unique(episode_index, return_index=True)
    order = np.argsort(first)
    episodes, first = episodes[order], first[order]
    ends = np.append(first[1:], len(episode_index))
    stretches = [strongest_stretch(score[s:t]) for s, t in zip(first, ends, strict=True)]
    evidence = np.array([max(total, 0.0) for _, _, total in stretches])
    demo_bad = bad[first]
    threshold = float(np.median(evidence[~demo_bad]))
    out = np.zeros(len(episode_index), dtype=bool)
    start = np.full(len(episodes), -1, dtype=np.int64)
    for e in np.flatnonzero(demo_bad):
        start[e] = max(0, stretches[e][0] - margin) if evidence[e] > threshold else 0
        out[first[e] + start[e] : ends[e]] = True
    return Departures(out, episodes, start, evidence, threshold)
