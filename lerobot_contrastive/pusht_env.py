"""What the plugin adds for LeRobot's Push-T env (`--env.type=pusht`): async eval workers that can build it, and
the `--env.obs_type` that gives a policy the observations it reads.

LeRobot 0.6.1's default eval env is `gym.vector.AsyncVectorEnv(..., context="forkserver")`, and two things break
it for gym-pusht (fixed here from the plugin; upstream fixes are in the README):
  1. its workers run `gym.make("gym_pusht/PushT-v0")` but only the parent imported `gym_pusht`
     (`EnvConfig.create_envs`), so the id is unknown there (`NamespaceNotFound`, then `ConnectionResetError`);
  2. `rollout` asks every sub-env for `task_description` and `task`; gym-pusht has neither, and an attribute
     error inside an async worker shuts the worker down (`'NoneType' object has no attribute 'send'`).
Importing this module gives the registered Push-T spec a wrapper holding the dataset's task string, and
forkserver workers fork from a server that imports this module first, so every worker has both.
"""

import multiprocessing

import gym_pusht  # noqa: F401  (registers gym_pusht/PushT-v0)
import gymnasium as gym
from gymnasium.envs.registration import WrapperSpec
from lerobot.envs.configs import PushtEnv
from lerobot.envs.utils import env_to_policy_features
from lerobot.utils.constants import ACTION

from lerobot_contrastive.data.zarr_import import PUSHT_TASK

GYM_ID = "gym_pusht/PushT-v0"
# The gym-pusht observation types that LeRobot's PushtEnv turns into policy features.
OBS_TYPES = ("environment_state_agent_pos", "pixels_agent_pos")


class PushTTask(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Push-T with the `task` / `task_description` attributes LeRobot's rollout reads from every sub-env."""

    task = task_description = PUSHT_TASK

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)


def _add_task_wrapper() -> None:
    """Appends PushTTask to the registered spec's `additional_wrappers`, which `gym.make` applies last."""
    spec = gym.registry[GYM_ID]
    if not any(w.name == PushTTask.__name__ for w in spec.additional_wrappers):
        spec.additional_wrappers = (
            *spec.additional_wrappers,
            WrapperSpec(PushTTask.__name__, f"{__name__}:PushTTask", {}),
        )


def preload_in_env_workers() -> None:
    """Makes forkserver workers import this module (after the default `__main__`) before they build an env.

    It acts only when a forkserver starts (lerobot-eval, lerobot-train's periodic eval) and costs nothing else.
    """
    multiprocessing.set_forkserver_preload(["__main__", __name__])


def obs_type_hint(needed: list[str]) -> str:
    """The `--env.obs_type` advice for a policy that reads the observation keys `needed`."""
    for obs_type in OBS_TYPES:
        provided = set(env_to_policy_features(PushtEnv(obs_type=obs_type))) - {ACTION}
        if set(needed) <= provided:
            return f"with `--env.type=pusht` pass `--env.obs_type={obs_type}`"
    return f"no `--env.obs_type` of `--env.type=pusht` ({', '.join(OBS_TYPES)}) provides them all"


def check_observation(needed: list[str], observation: dict) -> None:
    """Raises a ValueError naming the policy inputs `needed` that an env `observation` batch lacks."""
    missing = [key for key in needed if key not in observation]
    if missing:
        held = sorted(key for key in observation if key.startswith("observation."))
        raise ValueError(
            f"the policy reads {missing}, which the environment's observations do not hold (they hold {held}); "
            f"{obs_type_hint(needed)}."
        )


_add_task_wrapper()
