"""Consensus score of Push-T demonstrations (paper 3.3) and its binary / continuous labels.

``score = coverage + (1 - alignment / 180)`` per demonstration, from the block pose at its last frame
(or its best frame): coverage in [0, 1] of the goal T (gym-pusht geometry), alignment = absolute wrapped
angle error to the goal in degrees, so score is in [0, 2].

Binary labels threshold a per-demonstration value at ``center -/+ k scale``. The center and scale come from
one of ``STATISTICS``, each an estimate of the good demonstrations' center and spread that bad ones cannot drag
(the paper's mean / population std can be dragged far by them):

- ``top_cluster`` (default): the good demonstrations as the cluster at the top of the values, whatever their
  share: mean and std of the values within ``CLIP`` scales of the center, iterated from the median and MAD of
  the top ``TOP_START`` of the values (at least ``TOP_START_MIN``) until no value changes side. A window narrower than the cluster holds
  values spread nearly evenly across it, whose std exceeds the window's scale, so the window grows to the
  cluster's own spread and stops at the gap below it: it needs no good majority (from a handful of good demos
  among many bad ones to none bad). With at most ``TOP_START_MIN`` demos the top is all of them, as in ``clipped``
  (a labelled training run refuses labels of one class: ``label_checks``);
- ``clipped``: the same iteration from the median and the normal-consistent MAD of all values (assumes most
  demonstrations are good: with a bad majority its center is a bad demo's and it labels nearly all good);
- ``median_mad``: median and 1.4826 x median absolute deviation (breakdown point 50 %: a good majority too);
- ``mixture``: a two-component Gaussian mixture (sklearn) when BIC prefers it to one Gaussian; the
  higher-mean component's mean and std (handles half the demos bad); else mean and std;
- ``mean_std``: the paper's mu and sigma.
"""

import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from sklearn.mixture import GaussianMixture

from lerobot_contrastive.pusht import (
    SUCCESS_COVERAGE,
    alignment_error_deg,
    block_pose_from_keypoints,
    goal_coverage,
)


SIM_STATE = "simulator.state"
KEYPOINTS = "observation.environment_state"
REWARD = "next.reward"
RULES = ("lower_outliers", "paper_upper")
FRAMES = ("last", "best")
STATISTICS = ("top_cluster", "clipped", "median_mad", "mixture", "mean_std")
# The default statistic of the task score, and of the trajectory-consensus values (modes consensus and combined:
# their values do not pile up under a ceiling as task scores do, and top_cluster's window can stop short on a few
# lumpy values; benchmarks/results/label_quality_scarce.md has both with each statistic).
DEFAULT_STATISTIC = "top_cluster"
CONSENSUS_STATISTIC = "clipped"
DEFAULT_K = 3.0
CLIP = 3.0
MAD_TO_STD = 1.4826  # MAD of a normal distribution x 1.4826 = its std
TOP_START = 0.05  # top_cluster starts from the top 5 % of the values, at least TOP_START_MIN of them
TOP_START_MIN = 8  # (a median and MAD of fewer values can start a window too narrow to grow)


@dataclass(frozen=True)
class EpisodeScores:
    """Per-demonstration scores, all arrays of shape (E,) in episode order.

    ``alignment_deg`` is NaN when only ``next.reward`` was available (``source == "next.reward"``);
    the score then takes the alignment term as 1.
    """

    episode_index: np.ndarray
    coverage: np.ndarray
    alignment_deg: np.ndarray
    score: np.ndarray
    source: str


@dataclass(frozen=True)
class Threshold:
    """A binary labelling: ``good`` (E,) bool, and the center ``mu``, scale ``sigma`` and cut it came from."""

    good: np.ndarray
    mu: float
    sigma: float
    threshold: float
    rule: str
    k: float
    statistic: str = "mean_std"


def score_from_poses(block_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3) block poses (px, px, rad) -> coverage (N,), alignment (N,) degrees, score (N,)."""
    coverage = goal_coverage(block_pose)
    alignment = alignment_error_deg(np.asarray(block_pose)[:, 2])
    return coverage, alignment, coverage + (1.0 - alignment / 180.0)


def _check_finite(episode_index: np.ndarray, values: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
    if bad.any():
        episodes = np.unique(episode_index[bad])
        raise ValueError(f"non-finite (NaN/inf) {name} in episode(s) {episodes[:10].tolist()}")


def score_episodes(frames: Mapping[str, np.ndarray], frame: str = "last") -> EpisodeScores:
    """Scores every demonstration of a dataset.

    Args:
        frames: per-frame columns, each (N, ...), frames of one episode contiguous and in time order:
            ``episode_index`` (N,) and at least one of ``simulator.state`` (N, 5: agent x, y, block x, y,
            angle), ``observation.environment_state`` (N, 16: gym-pusht keypoints), ``next.reward`` (N,).
        frame: ``"last"`` scores each episode's last frame, ``"best"`` its highest-scoring frame.
    """
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    if "episode_index" not in frames:
        raise KeyError("frames lack 'episode_index'")
    episode_index = np.asarray(frames["episode_index"]).reshape(-1)
    episodes, starts = np.unique(episode_index, return_index=True)
    order = np.argsort(starts)
    episodes, starts = episodes[order], starts[order]
    ends = np.append(starts[1:], len(episode_index))
    # "last" only needs one pose per episode; "best" needs every frame.
    rows = ends - 1 if frame == "last" else np.arange(len(episode_index))

    if SIM_STATE in frames or KEYPOINTS in frames:
        source = SIM_STATE if SIM_STATE in frames else KEYPOINTS
        values = np.asarray(frames[source], dtype=np.float64)
        _check_finite(episode_index, values, source)
        poses = values[rows, 2:5] if source == SIM_STATE else block_pose_from_keypoints(values[rows])
        coverage, alignment, score = score_from_poses(poses)
    elif REWARD in frames:
        source = REWARD
        reward = np.asarray(frames[REWARD], dtype=np.float64).reshape(-1)
        _check_finite(episode_index, reward, REWARD)
        warnings.warn(
            f"no {SIM_STATE} or {KEYPOINTS}: coverage from {REWARD} (reward * {SUCCESS_COVERAGE}); "
            "alignment is unavailable and counted as perfect",
            stacklevel=2,
        )
        coverage = reward[rows] * SUCCESS_COVERAGE
        alignment = np.full_like(coverage, np.nan)
        score = coverage + 1.0
    else:
        raise KeyError(
            f"cannot score: the dataset has none of the features {SIM_STATE!r} (block pose), "
            f"{KEYPOINTS!r} (16-D keypoints) or {REWARD!r}"
        )

    if frame == "best":
        # Per-episode argmax over contiguous frame ranges.
        best = np.array([s + np.argmax(score[s:e]) for s, e in zip(starts, ends, strict=True)])
        coverage, alignment, score = coverage[best], alignment[best], score[best]
    return EpisodeScores(episodes, coverage, alignment, score, source)


def location_scale(values: np.ndarray, statistic: str = DEFAULT_STATISTIC) -> tuple[float, float]:
    """Center and scale (same units as ``values`` (E,)) of the good majority, by ``statistic`` (module doc)."""
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {STATISTICS}, got {statistic!r}")
    values = np.asarray(values, dtype=np.float64)
    if np.ptp(values) == 0:
        return float(values[0]), 0.0
    if statistic == "mean_std":
        return float(values.mean()), float(values.std())
    if statistic == "mixture":
        return _mixture(values)
    if statistic == "top_cluster":
        top = np.sort(values)[-max(TOP_START_MIN, int(np.ceil(TOP_START * len(values)))) :]
        center = float(np.median(top))
        scale = MAD_TO_STD * float(np.median(np.abs(top - center))) or float(top.std())  # std: tied top values
        return _clipped(values, center, scale)
    center = float(np.median(values))
    scale = MAD_TO_STD * float(np.median(np.abs(values - center)))
    if statistic == "median_mad":
        return center, scale
    return _clipped(values, center, scale)


def _clipped(values: np.ndarray, center: float, scale: float) -> tuple[float, float]:
    """Mean and std of the values within CLIP scales of the center, iterated from (center, scale) until no value
    changes side.

    Written by hand: scipy.stats.sigmaclip starts from the mean and std, which the outliers have already
    dragged; the start is what makes the clipping robust.
    """
    kept = np.abs(values - center) <= CLIP * scale
    for _ in range(1000):  # converges in a few steps; the cap only guards against a 2-cycle
        center, scale = float(values[kept].mean()), float(values[kept].std())
        now = np.abs(values - center) <= CLIP * scale
        if (now == kept).all():
            break
        kept = now
    return center, scale


def _mixture(values: np.ndarray) -> tuple[float, float]:
    # Fitted on standardised values so sklearn's covariance floor (reg_covar) is scale-free.
    mean, std = values.mean(), values.std()
    x = ((values - mean) / std)[:, None]
    one = GaussianMixture(1, random_state=0).fit(x)
    two = GaussianMixture(2, n_init=3, random_state=0).fit(x)
    if len(values) < 4 or two.bic(x) >= one.bic(x):
        return float(mean), float(std)
    high = int(np.argmax(two.means_[:, 0]))
    return float(mean + std * two.means_[high, 0]), float(std * np.sqrt(two.covariances_[high].ravel()[0]))


def threshold(
    values: np.ndarray, k: float = DEFAULT_K, rule: str = "lower_outliers", statistic: str = DEFAULT_STATISTIC
) -> Threshold:
    """Binary labels from (E,) values (higher is better), center mu and scale sigma from ``statistic``.

    ``lower_outliers``: good iff value >= mu - k sigma (most demos good, low outliers bad);
    ``paper_upper``: good iff value > mu + k sigma (the paper's D_consensus).
    All values equal labels every demo good (with a warning); no good demo raises, suggesting a k.
    """
    if not k > 0:
        raise ValueError(f"k must be > 0, got {k}")
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    values = np.asarray(values, dtype=np.float64)
    mu, sigma = location_scale(values, statistic)
    cut = mu - k * sigma if rule == "lower_outliers" else mu + k * sigma
    if np.ptp(values) == 0:
        warnings.warn("all values are equal (sigma = 0): every demonstration is labelled good", stacklevel=2)
        return Threshold(np.ones(len(values), dtype=bool), mu, sigma, cut, rule, k, statistic)
    good = values >= cut if rule == "lower_outliers" else values > cut
    if not good.any():
        # Largest k that keeps the best demo: (max - mu) / sigma for paper_upper.
        suggestion = 0.9 * (values.max() - mu) / sigma if sigma > 0 else 0.0
        raise ValueError(
            f"no demonstration is good under rule {rule!r} with k={k}, statistic {statistic!r} (mu={mu:.4f}, "
            f"sigma={sigma:.4f}, max={values.max():.4f}); try k <= {suggestion:.2f} or rule='lower_outliers'"
        )
    return Threshold(good, mu, sigma, cut, rule, k, statistic)


def normalise(score: np.ndarray) -> np.ndarray:
    """Min-max normalised score (E,) in [0, 1] (paper's score_norm); all equal -> all 1."""
    score = np.asarray(score, dtype=np.float64)
    span = score.max() - score.min()
    return np.ones_like(score) if span == 0 else (score - score.min()) / span
