"""Entry module that LeRobot's plugin discovery imports (distribution names starting with ``lerobot_policy_``)."""

import lerobot_contrastive.plugin  # noqa: F401  (importing registers the policy config and processor steps)
