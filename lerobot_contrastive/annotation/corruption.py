"""Push-T demonstrations corrupted with temporally correlated action noise, re-simulated for consistency.

With probability `p` an episode is corrupted: its actions (px) get noise that persists over time (`noise`), over the
whole episode or over one window of it, then the episode is replayed in gym-pusht from its initial state, so states,
keypoints and rewards derived from the corrupted episode stay physically consistent with its actions. Each corrupted
episode also gets its per-frame ground truth: the frames the noise was added to, and the later frames whose
re-simulated state departs from the original by more than `departure_px`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from lerobot_contrastive.annotation.noise import NOISE_KINDS, held_bias_noise, ou_noise
from lerobot_contrastive.pusht import block_keypoints, make_env, replay
from lerobot_contrastive.data.zarr_import import Episode

# A re-simulated frame whose agent or block (any of gym-pusht's 8 block keypoints) is more than this far from the
# original (px) counts as reached by the noise: the replay of unchanged actions reproduces recorded states to ~1e-5
# px, and 5 px is a third of the agent's radius (15 px).
DEPARTURE_PX = 5.0


@dataclass(frozen=True)
class Corruption:
    """What `corrupt` made: the new episodes, `corrupted` (N,) bool, per episode its noise `window` (start, stop)
    in frames (None: intact) and `frames`, a (T,) bool mask: noised or departed frames (all False when intact)."""

    episodes: list[Episode]
    corrupted: np.ndarray
    windows: list[tuple[int, int] | None]
    frames: list[np.ndarray]


def departure_px(original: np.ndarray, states: np.ndarray) -> np.ndarray:
    """(T,) px: per frame, the larger of the agent's displacement and the block's (its farthest keypoint) between
    two (T, 5) state sequences."""
    agent = np.linalg.norm(states[:, :2] - original[:, :2], axis=1)
    block = np.linalg.norm(block_keypoints(states[:, 2:]) - block_keypoints(original[:, 2:]), axis=2).max(axis=1)
    return np.maximum(agent, block)


def corrupt(
    episodes: Sequence[Episode],
    p: float | None,
    seed: int,
    kind: str = "ou",
    sigma: float = 20.0,
    theta: float = 0.15,
    magnitude: float = 25.0,
    duration: int = 10,
    keep_intact: int | None = None,
    window: int | None = None,
    departure_tol: float = DEPARTURE_PX,
) -> Corruption:
    """Corrupt each episode with probability `p`, or with `keep_intact` = K (and `p` None) every episode but K
    drawn uniformly without replacement (exactly K stay intact).

    kind "ou": Ornstein-Uhlenbeck noise (`sigma` px stationary std, `theta` mean reversion per step);
    kind "bias": a random `magnitude`-px offset held for `duration` steps, redrawn after each hold.
    `window`: the noise covers `window` consecutive steps whose start is drawn uniformly per episode (the whole
    episode when it is shorter); None: the whole episode. Corrupted episodes keep their initial state; their states
    are re-simulated with `replay` (images dropped: they would no longer match). Clean episodes are returned
    unchanged. A frame is marked when it is in the window or its state departs by more than `departure_tol` px
    (`departure_px`). Deterministic in `seed`; with `window` None the draws are those of earlier versions.
    """
    if (p is None) == (keep_intact is None):
        raise ValueError(f"give exactly one of p and keep_intact, got p={p}, keep_intact={keep_intact}")
    if p is not None and not 0.0 <= p <= 1.0:
        raise ValueError(f"p must be in [0, 1], got {p}")
    if keep_intact is not None and not 0 <= keep_intact <= len(episodes):
        raise ValueError(f"keep_intact must be in [0, {len(episodes)}] (the episodes given), got {keep_intact}")
    if kind not in NOISE_KINDS:
        raise ValueError(f"unknown noise kind {kind!r}, expected one of {NOISE_KINDS}")
    if window is not None and window < 1:
        raise ValueError(f"window must be a number of steps >= 1 (or None: the whole episode), got {window}")
    if not departure_tol >= 0:
        raise ValueError(f"departure_tol must be a number of px >= 0, got {departure_tol}")
    rng = np.random.default_rng(seed)
    if p is not None:
        corrupted = rng.random(len(episodes)) < p
    else:
        corrupted = np.ones(len(episodes), dtype=bool)
        corrupted[rng.permutation(len(episodes))[:keep_intact]] = False
    env = make_env()
    out, windows, frames = [], [], []
    for ep, bad in zip(episodes, corrupted, strict=True):
        n = len(ep.actions)
        if not bad:
            out.append(ep)
            windows.append(None)
            frames.append(np.zeros(n, dtype=bool))
            continue
        width = n if window is None else min(window, n)
        start = 0 if width == n else int(rng.integers(0, n - width + 1))
        noise = np.zeros((n, 2))
        if kind == "ou":
            noise[start : start + width] = ou_noise(width, rng, sigma, theta)
        else:
            noise[start : start + width] = held_bias_noise(width, rng, magnitude, duration)
        actions = np.clip(ep.actions + noise, 0.0, 512.0).astype(np.float32)
        states = replay(ep.states[0], actions, env).astype(np.float32)
        marked = departure_px(np.asarray(ep.states, np.float64), states.astype(np.float64)) > departure_tol
        marked[start : start + width] = True
        out.append(replace(ep, states=states, actions=actions, images=None))
        windows.append((start, start + width))
        frames.append(marked)
    return Corruption(out, corrupted, windows, frames)
