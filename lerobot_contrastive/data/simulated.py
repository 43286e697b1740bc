"""Push-T episodes made in gym-pusht by a scripted pusher (for tests that must not need ../shared)."""

from __future__ import annotations

import numpy as np

from lerobot_contrastive.pusht import GOAL_POSE, make_env, set_state_exact
from lerobot_contrastive.data.zarr_import import Episode


def simulate_episodes(n_episodes: int, max_steps: int, seed: int, images: bool = False) -> list[Episode]:
    """`n_episodes` episodes of `max_steps` 10 Hz steps from random gym-pusht reset states (deterministic in `seed`).

    images: also keep gym-pusht's own 96x96 RGB observation frame of every step (as its pixels observations).

    The pusher goes behind the block (on the side away from the goal, 40 px beyond its centre) and
    then drives through it towards the goal position, with small Gaussian jitter (2 px) on its target.
    """
    rng = np.random.default_rng(seed)
    env = make_env()
    episodes = []
    for _ in range(n_episodes):
        env.reset(seed=int(rng.integers(2**31)))  # gym-pusht's own random initial state
        set_state_exact(env, env.get_obs())
        states, actions, frames = [], [], []
        for _ in range(max_steps):
            state = env.get_obs()
            if images:
                frames.append(env._render())  # the frame gym-pusht returns as its `pixels` observation
            block, agent = state[2:4], state[:2]
            to_goal = GOAL_POSE[:2] - block
            direction = to_goal / (np.linalg.norm(to_goal) + 1e-6)
            behind = block - 40.0 * direction
            target = behind if np.linalg.norm(agent - behind) > 20.0 else block + 30.0 * direction
            action = np.clip(target + rng.normal(0.0, 2.0, 2), 0.0, 512.0)
            states.append(state)
            actions.append(action)
            env.step(action)
        episodes.append(
            Episode(
                np.asarray(states, np.float32), np.asarray(actions, np.float32), np.stack(frames) if images else None
            )
        )
    return episodes
