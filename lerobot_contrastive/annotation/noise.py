"""Temporally correlated action noise (paper section 3.4): (n_steps, 2) offsets in px that persist over time.

Numpy only: the policy's sampled negatives draw it in every training process. `corruption.corrupt` adds it
to whole demonstrations and re-simulates them in gym-pusht.
"""

import numpy as np

NOISE_KINDS = ("ou", "bias")


def ou_noise(n_steps: int, rng: np.random.Generator, sigma: float = 20.0, theta: float = 0.15) -> np.ndarray:
    """(n_steps, 2) Ornstein-Uhlenbeck noise (px), started at 0: x += -theta * x + sigma_step * N(0, 1).

    `sigma` is the stationary standard deviation in px; `theta` the per-step (10 Hz) mean reversion,
    so the correlation time is ~1/theta = ~7 steps (0.7 s).
    """
    sigma_step = sigma * np.sqrt(1.0 - (1.0 - theta) ** 2)
    x = np.zeros(2)
    out = np.empty((n_steps, 2))
    for t in range(n_steps):
        out[t] = x
        x = (1.0 - theta) * x + sigma_step * rng.standard_normal(2)
    return out


def held_bias_noise(n_steps: int, rng: np.random.Generator, magnitude: float = 25.0, duration: int = 10) -> np.ndarray:
    """(n_steps, 2) piecewise-constant noise (px): a random direction of length `magnitude` held `duration` steps."""
    n_blocks = -(-n_steps // duration)
    angle = rng.uniform(0.0, 2 * np.pi, n_blocks)
    offsets = magnitude * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return np.repeat(offsets, duration, axis=0)[:n_steps]
