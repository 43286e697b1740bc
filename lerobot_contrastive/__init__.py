"""lerobot-contrastive: consensus-annotated demonstrations and a contrastive Consistency Policy for LeRobot.

Importing the package registers, with LeRobot, the ``contrastive_consistency`` policy config
(draccus choice registry) and the ``consensus_annotation`` and ``nearest_bad_chunks`` processor steps
(ProcessorStepRegistry), and
makes LeRobot's async Push-T eval workers able to build the env (see ``pusht_env``); it also installs the
cached-column dataset reader (``data/fast_reader.py``; ``LEROBOT_CONTRASTIVE_FAST_READER=0`` keeps LeRobot's own).
"""

from lerobot_contrastive import quiet  # noqa: F401, I001  (first: silences pygame's import warning)
from lerobot_contrastive.annotation.processor_step import ConsensusAnnotationStep
from lerobot_contrastive.data import fast_reader
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.negatives import NearestBadChunksStep
from lerobot_contrastive.pusht_env import preload_in_env_workers

preload_in_env_workers()
fast_reader.install()

__all__ = ["ConsensusAnnotationStep", "ContrastiveConsistencyConfig", "NearestBadChunksStep"]
