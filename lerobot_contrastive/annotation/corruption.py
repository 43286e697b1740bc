"""Push-T demonstrations corrupted with temporally correlated action noise, re-simulated for consistency.

With probability `p` an episode is corrupted: its actions (px) get noise that persists over time (`noise`),
then the episode is replayed in gym-pusht from its initial state, so states, keypoints and rewards
derived from the corrupted episode stay physically consistent with its actions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from lerobot_contrastive.annotation.noise import NOISE_KINDS, held_bias_noise, ou_noise
from lerobot_contrastive.pusht import make_env, replay
from lerobot_contrastive.data.zarr_import import Episode


def corrupt_episodes(
    episodes: Sequence[Episode],
    p: float | None,
    seed: int,
    kind: str = "ou",
    sigma: float = 20.0,
    theta: float = 0.15,
    magnitude: float = 25.0,
    duration: int = 10,
    keep_intact: int | None = None,
) -> tuple[list[Episode], np.ndarray]:
    """Corrupt each episode with probability `p`, or with `keep_intact` = K (and `p` None) every episode but K
    drawn uniformly without replacement (exactly K stay intact); returns (new episodes, corrupted (N,) bool).

    kind "ou": Ornstein-Uhlenbeck noise (`sigma` px stationary std, `theta` mean reversion per step);
    kind "bias": a random `magnitude`-px offset held for `duration` steps, redrawn after each hold.
    Corrupted episodes keep their initial state; their states are re-simulated with `replay`
    (images dropped: they would no longer match). Clean episodes are returned unchanged.
    Deterministic in `seed`.
    """
    if (p is None) == (keep_intact is None):
        raise ValueError(f"give exactly one of p and keep_intact, got p={p}, keep_intact={keep_intact}")
    if p is not None and not 0.0 <= p <= 1.0:
        raise ValueError(f"p must be in [0, 1], got {p}")
    if keep_intact is not None and not 0 <= keep_intact <= len(episodes):
        raise ValueError(f"keep_intact must be in [0, {len(episodes)}] (the episodes given), got {keep_intact}")
    if kind not in NOISE_KINDS:
        raise ValueError(f"unknown noise kind {kind!r}, expected one of {NOISE_KINDS}")
    rng = np.random.default_rng(seed)
    if p is not None:
        corrupted = rng.random(len(episodes)) < p
    else:
        corrupted = np.ones(len(episodes), dtype=bool)
        corrupted[rng.permutation(len(episodes))[:keep_intact]] = False
    env = make_env()
    out = []
    for ep, bad in zip(episodes, corrupted, strict=False):
        if not bad:
            out.append(ep)
            continue
        n = len(ep.actions)
        if kind == "ou":
            noise = ou_noise(n, rng, sigma, theta)
        else:
            noise = held_bias_noise(n, rng, magnitude, duration)
        actions = np.clip(ep.actions + noise, 0.0, 512.0).astype(np.float32)
        states = replay(ep.states[0], actions, env).astype(np.float32)
        out.append(replace(ep, states=states, actions=actions, images=None))
    return out, corrupted
