"""The plugin's additions for LeRobot's Push-T env: the task wrapper and the policy/env observation check.

The async eval itself runs end to end in tests/test_lerobot_integration.py (stock lerobot-eval, default env).
"""

import gymnasium as gym
import pytest
import torch

from lerobot_contrastive import pusht_env
from lerobot_contrastive.data.zarr_import import PUSHT_TASK
from tests.policy_helpers import STATE_DIM, make_policy

STATE, ENV_STATE, IMAGE = "observation.state", "observation.environment_state", "observation.image"


def test_pusht_made_by_id_holds_the_task_lerobot_rollout_asks_for():
    env = gym.make(pusht_env.GYM_ID, obs_type="environment_state_agent_pos")
    assert env.get_wrapper_attr("task") == env.get_wrapper_attr("task_description") == PUSHT_TASK
    assert env.get_wrapper_attr("_max_episode_steps") == 300  # the wrappers below ours still answer
    env.close()


@pytest.mark.parametrize(
    ("needed", "hint"),
    [
        ([STATE, ENV_STATE], "--env.obs_type=environment_state_agent_pos"),
        ([IMAGE, STATE], "--env.obs_type=pixels_agent_pos"),
        ([IMAGE, ENV_STATE], "no `--env.obs_type`"),
    ],
)
def test_obs_type_hint_names_the_obs_type_that_provides_the_inputs(needed, hint):
    assert hint in pusht_env.obs_type_hint(needed)


def test_a_state_policy_on_image_observations_names_the_feature_and_the_obs_type():
    policy = make_policy()
    observation = {STATE: torch.zeros(2, STATE_DIM), IMAGE: torch.zeros(2, 3, 96, 96)}
    with pytest.raises(ValueError, match=r"\['observation.environment_state'\].*environment_state_agent_pos"):
        policy.select_action(observation)
