"""Push-T geometry and physics on top of gym-pusht (pixel units of the 512x512 table, radians).

Everything here delegates to gym-pusht's own `PushTEnv` (physics, T shapes, goal body,
`get_keypoints`) and to shapely (`pymunk_to_shapely` polygons) so that coverage, keypoints and
replays agree with what the simulator computes for reward.
"""

from __future__ import annotations

import numpy as np
import pymunk
import shapely
from gym_pusht.envs.pusht import PushTEnv, pymunk_to_shapely

GOAL_POSE = np.array([256.0, 256.0, np.pi / 4])
SUCCESS_COVERAGE = 0.95


def make_env() -> PushTEnv:
    """A reset gym-pusht env with state observations (agent_x, agent_y, block_x, block_y, block_angle)."""
    env = PushTEnv(obs_type="state", render_mode="rgb_array")
    env.reset(seed=0)
    return env


def set_state_exact(env: PushTEnv, state5) -> None:
    """Put `env` (fresh physics, zero velocities) in the exact 5-D state (px, px, px, px, rad).

    The trap: gym-pusht's `_set_state` (used by `reset(options={"reset_to_state": s})`) sets the
    block *position* before its *angle*. pymunk rotates a body about its centre of gravity, which
    for the T is offset (0, 45) from the body origin, so the block origin ends up up to ~90 px away
    from the requested pose and replays of recorded actions diverge. Setting the angle first and
    then the position puts the origin exactly where requested.
    """
    state5 = np.asarray(state5, dtype=np.float64)
    env._setup()  # gym-pusht's own fresh space/bodies (zero velocities), as reset() does
    env.agent.position = state5[:2].tolist()
    env.block.angle = float(state5[4])
    env.block.position = state5[2:4].tolist()
    env.space.step(env.dt)  # as gym-pusht's _set_state: let the physics take effect


def _template() -> tuple[np.ndarray, list[pymunk.Poly]]:
    """gym-pusht's 8 T keypoints at pose (0, 0, 0), shape (8, 2), and the block shapes."""
    space = pymunk.Space()
    body, shapes = PushTEnv.add_tee(space, (0, 0), 0)
    return PushTEnv.get_keypoints(shapes), shapes


_LOCAL_KP, _TEE_SHAPES = _template()
_GOAL_GEOM = pymunk_to_shapely(PushTEnv.get_goal_pose_body(GOAL_POSE), _TEE_SHAPES)


def _rotation(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (N, 2, 2)


def block_keypoints(block_pose) -> np.ndarray:
    """(N, 3) block poses (x, y, angle) -> (N, 8, 2) gym-pusht keypoints (px).

    Same math as `PushTEnv.get_keypoints` (local vertex rotated by the angle, plus the body
    position), applied to gym-pusht's own local vertices but vectorised over N poses.
    """
    pose = np.asarray(block_pose, dtype=np.float64).reshape(-1, 3)
    return np.einsum("nij,kj->nki", _rotation(pose[:, 2]), _LOCAL_KP) + pose[:, None, :2]


def block_pose_from_keypoints(kp) -> np.ndarray:
    """(N, 16) or (N, 8, 2) keypoints -> (N, 3) poses (x, y, angle in [0, 2pi)), least-squares rigid fit.

    Hand-written 2-D Procrustes (no library fits a 2-D rigid transform without scaling/reflection):
    exact inverse of `block_keypoints` for noise-free keypoints.
    """
    kp = np.asarray(kp, dtype=np.float64).reshape(-1, 8, 2)
    mu_l = _LOCAL_KP.mean(0)
    mu_w = kp.mean(1)
    loc = _LOCAL_KP - mu_l
    wrl = kp - mu_w[:, None]
    dot = np.einsum("kj,nkj->n", loc, wrl)
    cross = np.einsum("k,nk->n", loc[:, 0], wrl[:, :, 1]) - np.einsum("k,nk->n", loc[:, 1], wrl[:, :, 0])
    angle = np.arctan2(cross, dot)
    pos = mu_w - np.einsum("nij,j->ni", _rotation(angle), mu_l)
    return np.concatenate([pos, np.mod(angle, 2 * np.pi)[:, None]], axis=1)


def goal_coverage(block_pose) -> np.ndarray:
    """(N, 3) block poses -> (N,) intersection area / goal area in [0, 1], as `PushTEnv._get_coverage`.

    Builds the same two-rectangle MultiPolygon as gym-pusht's `pymunk_to_shapely` (vertex order
    included), but with shapely's vectorised constructors.
    """
    kp = block_keypoints(block_pose)
    rects = [np.concatenate([kp[:, i : i + 4], kp[:, i : i + 1]], axis=1) for i in (0, 4)]
    polys = np.stack([shapely.polygons(r) for r in rects], axis=1)  # (N, 2)
    blocks = shapely.multipolygons(polys)
    return shapely.area(shapely.intersection(_GOAL_GEOM, blocks)) / _GOAL_GEOM.area


def alignment_error_deg(block_angle) -> np.ndarray:
    """(N,) block angles (rad) -> (N,) absolute wrapped difference to the goal angle, degrees in [0, 180]."""
    diff = np.asarray(block_angle, dtype=np.float64) - GOAL_POSE[2]
    return np.degrees(np.abs(np.arctan2(np.sin(diff), np.cos(diff))))


def reward_from_coverage(cov) -> np.ndarray:
    """gym-pusht's reward: clip(coverage / 0.95, 0, 1)."""
    return np.clip(np.asarray(cov) / SUCCESS_COVERAGE, 0.0, 1.0)


def replay(initial_state5, actions, env: PushTEnv | None = None) -> np.ndarray:
    """Simulate `actions` (T, 2) px targets from `initial_state5`; returns (T, 5) states, row t BEFORE action t.

    Uses gym-pusht's own PD control + physics (`env.step`), state observations only (no rendering).
    """
    env = make_env() if env is None else env
    set_state_exact(env, initial_state5)
    actions = np.asarray(actions, dtype=np.float64)
    states = np.empty((len(actions), 5))
    for t, action in enumerate(actions):
        states[t] = env.get_obs()
        env.step(action)
    return states
