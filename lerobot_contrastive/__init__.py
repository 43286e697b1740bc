"""lerobot-contrastive: consensus-annotated demonstrations and a contrastive Consistency Policy for LeRobot.

Importing the package imports neither torch nor LeRobot (the experiment runner and the reports need neither); it
only installs ``quiet``'s filter before anything imports pygame. LeRobot's plugin discovery imports
``lerobot_contrastive.plugin``, which registers the policy and the processor steps; import it yourself to use them
in a process that lerobot-train or lerobot-eval did not start.
"""

from lerobot_contrastive import quiet  # noqa: F401  (silences pygame's import warning)
