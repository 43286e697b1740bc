"""lerobot-contrastive: consensus-annotated demonstrations and a contrastive Consistency Policy for LeRobot.

Importing the package registers, with LeRobot, the ``contrastive_consistency`` policy config
(draccus choice registry) and the ``consensus_annotation`` processor step (ProcessorStepRegistry).
"""

from lerobot_contrastive.annotation.processor_step import ConsensusAnnotationStep
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig

__all__ = ["ConsensusAnnotationStep", "ContrastiveConsistencyConfig"]
