"""The block pose of Push-T image datasets (the hub's lerobot/pusht schemas hold none), from their frames.

Analysis by synthesis with gym-pusht's own renderer: the 96x96 frames of the Diffusion Policy demos are
gym-pusht renders (mean absolute pixel difference 0.03 at the recorded state, 0.3-0.5 with the block turned by
2 degrees), so the pose (x, y, angle) whose render best matches a frame, the agent at its recorded position,
is the block pose. Scipy's Nelder-Mead refines a coarse angle search. A whole episode follows by replaying
its recorded actions in gym-pusht from the pose fitted to its first frame (replays from the exact state
reproduce the recorded trajectories, from a fitted one they can drift where the agent pushes), and its last
frame's pose, the one that is scored, is refitted to the last image (from the replayed pose and from a fresh
search).
"""

import numpy as np
from gym_pusht.envs.pusht import PushTEnv
from scipy.optimize import minimize

from lerobot_contrastive.pusht import make_env, replay, set_state_exact

WORLD = 512.0  # gym-pusht's table, px; frames are rendered at WORLD / image width px per pixel
BLOCK_RGB = np.array([119.0, 136.0, 153.0])  # pygame's LightSlateGray, the block's colour
COARSE_ANGLES = 24
SIMPLEX = np.array([4.0, 4.0, np.radians(4.0)])  # initial Nelder-Mead steps: px, px, rad


def render(env: PushTEnv, agent_xy, block_pose) -> np.ndarray:
    """(H, W, 3) float frame of gym-pusht with the agent at `agent_xy` (px) and the block at (x, y, angle)."""
    set_state_exact(env, np.concatenate([agent_xy, block_pose]))
    return env._render().astype(np.float64)  # what gym-pusht returns as its `pixels` observation


def _block_centroid(image: np.ndarray) -> np.ndarray:
    """Centroid (x, y) in px of the pixels of the block's colour; raises if there are none."""
    mask = np.abs(image - BLOCK_RGB).max(axis=-1) < 30
    if not mask.any():
        raise ValueError("no block-coloured pixels in the frame: not a gym-pusht Push-T render")
    rows, cols = np.nonzero(mask)
    scale = WORLD / image.shape[1]
    return np.array([cols.mean() + 0.5, rows.mean() + 0.5]) * scale


def fit_block_pose(image, agent_xy, env: PushTEnv | None = None, init=None) -> np.ndarray:
    """(x, y, angle) of the block in a (H, W, 3) uint8 frame, the agent at `agent_xy`.

    Nelder-Mead from the best pose of a coarse angle search (the block placed on the frame's block-coloured
    centroid) and, when given, from `init` (e.g. a replayed pose); the pose whose render is closest wins.
    """
    env = make_env() if env is None else env
    frame = np.asarray(image, dtype=np.float64)
    agent_xy = np.asarray(agent_xy, dtype=np.float64)

    def error(pose) -> float:
        return float(np.abs(render(env, agent_xy, pose) - frame).mean())

    target = _block_centroid(frame)
    coarse = []
    for angle in np.linspace(0, 2 * np.pi, COARSE_ANGLES, endpoint=False):
        # Place the block so that its rendered centroid lands on the frame's.
        offset = _block_centroid(render(env, agent_xy, np.array([256.0, 256.0, angle]))) - 256.0
        coarse.append(np.array([*(target - offset), angle]))
    starts = [min(coarse, key=error)] + ([np.asarray(init, dtype=np.float64)] if init is not None else [])
    fits = [
        minimize(error, start, method="Nelder-Mead", options={"initial_simplex": np.vstack([start, start + np.diag(SIMPLEX)]),
                 "xatol": 0.05, "fatol": 1e-4, "maxfev": 400})
        for start in starts
    ]  # fmt: skip
    pose = min(fits, key=lambda fit: fit.fun).x
    pose[2] = np.mod(pose[2], 2 * np.pi)
    return pose


def episode_states(first_image, last_image, agent_xy, actions, env: PushTEnv | None = None) -> np.ndarray:
    """(T, 5) simulator states of one episode: agent_xy (T, 2) px as recorded, the block replayed from the pose
    fitted to `first_image` under `actions` (T, 2), and its last row refitted to `last_image`."""
    env = make_env() if env is None else env
    agent_xy = np.asarray(agent_xy, dtype=np.float64)
    start = fit_block_pose(first_image, agent_xy[0], env)
    states = replay(np.concatenate([agent_xy[0], start]), actions, env)
    states[:, :2] = agent_xy
    states[-1, 2:] = fit_block_pose(last_image, agent_xy[-1], env, init=states[-1, 2:])
    return states


def states_from_images(dataset, episode_index, agent_xy, actions, image_key: str = "observation.image") -> np.ndarray:
    """(N, 5) simulator states of every frame of `dataset` (a LeRobotDataset with a 96x96 Push-T camera), from the
    first and last frame of each episode (`episode_states`); per-frame columns (N,), (N, 2), (N, 2) in dataset
    order. Frames are read through the dataset, so PNG and video datasets both work."""
    if image_key not in dataset.meta.features:
        raise KeyError(f"recovering the block pose from images needs `{image_key}`, which the dataset lacks")
    episode_index = np.asarray(episode_index).reshape(-1)
    env = make_env()
    states = np.empty((len(episode_index), 5))
    bounds = np.flatnonzero(np.diff(episode_index, prepend=-1, append=-1))  # starts of contiguous episodes
    for start, end in zip(bounds[:-1], bounds[1:], strict=True):
        first, last = (_frame(dataset[int(i)][image_key]) for i in (start, end - 1))
        states[start:end] = episode_states(first, last, agent_xy[start:end], actions[start:end], env)
    return states


def _frame(image) -> np.ndarray:
    """LeRobot's (3, H, W) float image in [0, 1] -> (H, W, 3) uint8."""
    return (image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
