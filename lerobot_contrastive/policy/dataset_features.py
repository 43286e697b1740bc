"""The training dataset provides what the policy's config reads: checked when the policy is built for training.

LeRobot's `make_policy` takes the policy's input features from the dataset only when the config names none; a
config that fixes them (`policy.input_features`, as a state run's `train_config.json` or checkpoint does) keeps
them whatever the dataset holds, and LeRobot checks the cameras only (`validate_visual_features_consistency`,
after the policy is built; its `check_state` is a TODO), so a state-only recipe on an image-only dataset used to
fail at the first step with `KeyError: 'observation.state'`. `check_dataset_provides` is called by the policy's
`__init__` with the dataset LeRobot's `make_policy` records on the config (`_runtime_dataset_meta`); without one
(lerobot-eval, a policy built by hand) it checks nothing.
"""

from lerobot.configs.types import FeatureType
from lerobot.utils.feature_utils import dataset_to_policy_features

from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig

# Input features matched by name: the vectors. Cameras may come under other names through `--rename_map`
# (which the policy never sees); LeRobot's own camera check covers them.
VECTOR_TYPES = (FeatureType.STATE, FeatureType.ENV)


def check_dataset_provides(config: ContrastiveConsistencyConfig) -> None:
    """A ValueError naming each vector input of `config` that the training dataset lacks or holds in another shape,
    what the dataset has instead, and the fix."""
    meta = getattr(config, "_runtime_dataset_meta", None)
    if getattr(meta, "features", None) is None:
        return
    provided = dataset_to_policy_features(meta.features)
    wanted = {key: ft for key, ft in config.input_features.items() if ft.type in VECTOR_TYPES}
    missing = sorted(key for key in wanted if key not in provided)
    reshaped = sorted(
        f"`{key}` {tuple(ft.shape)} (the dataset's is {tuple(provided[key].shape)})"
        for key, ft in wanted.items()
        if key in provided and tuple(provided[key].shape) != tuple(ft.shape)
    )
    if not missing and not reshaped:
        return
    has = ", ".join(f"`{key}`" for key, ft in provided.items() if ft.type is not FeatureType.ACTION) or "nothing"
    problems = ([f"lacks {', '.join(f'`{key}`' for key in missing)}"] if missing else []) + (
        [f"holds another shape than {', '.join(reshaped)}"] if reshaped else []
    )
    raise ValueError(
        f"The policy's config reads {', '.join(f'`{key}`' for key in sorted(wanted))}, but the training dataset "
        f"{getattr(meta, 'repo_id', '')} at {meta.root} {' and '.join(problems)} (its inputs: {has}): these input "
        "features were fixed by the config (`policy.input_features`, as in a train_config.json or checkpoint of "
        "another dataset); train from a config without them (lerobot-train then takes the dataset's own), or on a "
        "dataset that has them."
    )
