"""Push-T geometry and replay, against gym-pusht's own env."""

import numpy as np
import pytest

from lerobot_contrastive import pusht as P
from lerobot_contrastive.data.zarr_import import read_zarr_episodes


def random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(50, 450, n), rng.uniform(50, 450, n), rng.uniform(0, 2 * np.pi, n)], axis=1)


def test_goal_pose_is_full_coverage_and_zero_alignment_error():
    assert P.goal_coverage(P.GOAL_POSE[None])[0] == pytest.approx(1.0)
    assert P.alignment_error_deg(P.GOAL_POSE[None, 2])[0] == pytest.approx(0.0)
    assert P.reward_from_coverage(np.array([1.0, 0.95, 0.475, -0.1])).tolist() == pytest.approx([1, 1, 0.5, 0])


def test_alignment_error_wraps_angles():
    goal = np.pi / 4
    angles = np.array([goal + 2 * np.pi, goal - np.radians(10), goal + np.radians(350), goal + np.pi, goal - np.pi])
    np.testing.assert_allclose(P.alignment_error_deg(angles), [0, 10, 10, 180, 180], atol=1e-9)


def test_keypoints_and_coverage_match_gym_pusht_env():
    env = P.make_env()
    poses = random_poses(20)
    kp = P.block_keypoints(poses)
    assert kp.shape == (20, 8, 2)
    for pose, k, cov in zip(poses, kp, P.goal_coverage(poses), strict=False):
        P.set_state_exact(env, np.r_[100.0, 100.0, pose])
        np.testing.assert_allclose(k, env.get_keypoints(env._block_shapes), atol=1e-9)
        assert cov == pytest.approx(env._get_coverage(), abs=1e-12)


def test_keypoint_round_trip_both_layouts():
    poses = random_poses(50, seed=1)
    kp = P.block_keypoints(poses)
    for layout in (kp, kp.reshape(50, 16)):
        back = P.block_pose_from_keypoints(layout)
        np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-9)
        np.testing.assert_allclose(np.cos(back[:, 2] - poses[:, 2]), 1.0, atol=1e-12)
        assert ((back[:, 2] >= 0) & (back[:, 2] < 2 * np.pi)).all()


def test_set_state_exact_lands_on_requested_state():
    env = P.make_env()
    state = np.array([100.0, 120.0, 300.0, 200.0, 1.0])
    P.set_state_exact(env, state)
    np.testing.assert_allclose(env.get_obs(), state, atol=1e-9)


def test_gym_pusht_reset_to_state_is_wrong():
    """The documented trap: gym-pusht sets block position before angle, so the block lands elsewhere."""
    env = P.make_env()
    state = np.array([100.0, 120.0, 300.0, 200.0, 1.0])
    obs, _ = env.reset(options={"reset_to_state": state})
    assert np.linalg.norm(obs[2:4] - state[2:4]) > 20.0


def test_replay_reproduces_real_episodes(pusht_zarr):
    episodes = read_zarr_episodes(pusht_zarr, episodes=[0, 1, 2, 100, 205])
    env = P.make_env()
    for ep in episodes:
        states = P.replay(ep.states[0], ep.actions, env)
        assert states.shape == ep.states.shape
        assert np.abs(states[:, :4] - ep.states[:, :4]).max() < 1e-3


def test_replay_from_gym_reset_to_state_diverges(pusht_zarr):
    """Replaying from gym-pusht's own reset_to_state drifts far from the recorded trajectory."""
    (ep,) = read_zarr_episodes(pusht_zarr, episodes=[0])
    env = P.make_env()
    env.reset(options={"reset_to_state": ep.states[0]})
    block = []
    for action in ep.actions:
        block.append(env.get_obs()[2:4])
        env.step(action)
    assert np.abs(np.array(block) - ep.states[:, 2:4]).max() > 10.0
