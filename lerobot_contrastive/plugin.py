"""What LeRobot's plugin discovery runs (through ``lerobot_policy_contrastive``) in every lerobot-train and
lerobot-eval process: registers the ``contrastive_consistency`` policy config (draccus choice registry) and the
``consensus_annotation`` and ``nearest_bad_chunks`` processor steps (ProcessorStepRegistry), makes LeRobot's async
Push-T eval workers able to build the env (see ``pusht_env``), installs the cached-column dataset reader
(``data/fast_reader.py``; ``LEROBOT_CONTRASTIVE_FAST_READER=0`` keeps LeRobot's own) and the orderly end of
multi-process training (``clean_exit.py``; ``LEROBOT_CONTRASTIVE_CLEAN_EXIT=0`` keeps accelerate's own).

Import it to get the same in a process of your own: ``import lerobot_contrastive.plugin``.
"""

from lerobot_contrastive import clean_exit
from lerobot_contrastive.annotation.processor_step import ConsensusAnnotationStep
from lerobot_contrastive.data import fast_reader
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.negatives import NearestBadChunksStep
from lerobot_contrastive.pusht_env import preload_in_env_workers

preload_in_env_workers()
fast_reader.install()
clean_exit.install()

__all__ = ["ConsensusAnnotationStep", "ContrastiveConsistencyConfig", "NearestBadChunksStep"]
