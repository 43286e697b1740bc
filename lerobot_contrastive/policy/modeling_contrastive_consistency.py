"""ContrastiveConsistencyPolicy: Consistency Policy + contrastive objective + contrastive decoding, on LeRobot.

LeRobot's interface over `ContrastiveConsistencyModel` (policy/model.py: the networks, the losses, the EMA and
sampling), as LeRobot's `DiffusionPolicy` over its `DiffusionModel`: the observation and action queues,
`select_action` / `predict_action_chunk`, `forward` (the training loss), `update` (the EMA; lerobot-train calls it
after each optimizer step) and `get_optim_params`. Its checkpoint hooks (building a distill policy from its teacher,
saving inference exports, loading them, Hub pushes) delegate to policy/checkpointing.py; `from_pretrained` hands
the training dataset to the preprocessor loaded next (annotation/provenance.py).
"""

from collections import deque
from pathlib import Path

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from lerobot.utils.constants import ACTION
from torch import Tensor

from lerobot_contrastive.annotation import provenance
from lerobot_contrastive.policy import checkpointing
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.dataset_features import check_dataset_provides
from lerobot_contrastive.policy.model import ContrastiveConsistencyModel
from lerobot_contrastive.policy.processor_contrastive_consistency import dataset_bound_steps
from lerobot_contrastive.pusht_env import check_observation


class ContrastiveConsistencyPolicy(PreTrainedPolicy):
    """One-step action chunks (Consistency Policy) that prefer good over bad demonstrations."""

    config_class = ContrastiveConsistencyConfig
    name = "contrastive_consistency"

    def __init__(self, config: ContrastiveConsistencyConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        check_dataset_provides(config)
        self.config = config
        # Built for training: a fresh teacher loads its pretrained vision weights, a student reads its teacher.
        # Loading a checkpoint does neither: the checkpoint's weights replace them.
        fresh = not checkpointing.is_loading_checkpoint()
        self.model = ContrastiveConsistencyModel(config, pretrained_backbone=fresh and config.stage == "teacher")
        if fresh and config.stage == "distill":
            checkpointing.load_teacher(self.model, config.teacher_path)
        self._teacher_pending = False
        self.reset()

    @classmethod
    def from_pretrained(cls, *args, **kwargs):
        """LeRobot's loading, leaving no temporary config file behind; with a training dataset (`make_policy`'s
        `dataset_meta`), the preprocessor loaded next rebuilds its dataset-bound tables (quality labels, negatives)
        from that dataset when they came from another (annotation/provenance.py)."""
        with checkpointing.loading_checkpoint(), checkpointing.private_tempdir():
            policy = super().from_pretrained(*args, **kwargs)
        if kwargs.get("dataset_meta") is not None:
            provenance.hand_over_training_dataset(dataset_bound_steps(policy.config))
        return policy

    def get_optim_params(self) -> list[torch.nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self):
        """Clears the observation and action queues; call on env.reset()."""
        self._queues = {key: deque(maxlen=self.config.n_obs_steps) for key in self.model.observation_encoder.keys}
        self._queues[ACTION] = deque(maxlen=self.config.n_action_steps)

    # -------------------------------------------------------------------------------------------- training
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Total loss (scalar, or (B,) with reduction="none") and each term for lerobot-train's log."""
        return self.model.compute_loss(batch, reduction)

    def update(self) -> None:
        """The EMA step after each optimizer step (lerobot-train calls `update` when a policy has one)."""
        self.model.update()

    def train(self, mode: bool = True):
        """nn.Module.train; training a distill policy loaded from an inference export first reads its teacher."""
        if mode and self._teacher_pending:
            checkpointing.load_pending_teacher(self.model, self.config.teacher_path)
            self._teacher_pending = False
        return super().train(mode)

    # ------------------------------------------------------------------------------------------- inference
    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The n_action_steps actions to execute, (B, n_action_steps, A), from (B, n_obs, ...) observations."""
        keys = self.model.observation_encoder.keys
        if len(self._queues[keys[0]]) > 0:
            batch = {key: torch.stack(list(self._queues[key]), dim=1) for key in keys}
        start = self.config.n_obs_steps - 1
        return self.model.generate_chunk(batch)[:, start : start + self.config.n_action_steps]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One action (B, A) per call; a new chunk is generated every n_action_steps calls."""
        check_observation(list(self.config.input_features), batch)
        batch = {k: v for k, v in batch.items() if k != ACTION}
        self._queues = populate_queues(self._queues, batch)
        if len(self._queues[ACTION]) == 0:
            self._queues[ACTION].extend(self.predict_action_chunk(batch).transpose(0, 1))
        return self._queues[ACTION].popleft()

    # ---------------------------------------------------------------------- saving and loading (checkpointing.py)
    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        """A full checkpoint (for `--resume`), or within `checkpointing.inference_export()` what inference reads."""
        super()._save_pretrained(save_directory, state_dict=checkpointing.saved_state(self, state_dict))

    def push_model_to_hub(self, cfg, *args, **kwargs):
        """LeRobot's push (lerobot-train's `--policy.push_to_hub=true`) of an inference export; a failed push is one
        line naming the complete local checkpoint and how to push it (`checkpointing.push_failed`)."""
        with checkpointing.inference_export():
            try:
                return super().push_model_to_hub(cfg, *args, **kwargs)
            except checkpointing.HUB_ERRORS as err:
                raise checkpointing.push_failed(self.config.repo_id, cfg, err) from err

    def push_to_hub(self, *args, **kwargs):
        """`HubMixin.push_to_hub` of an inference export."""
        with checkpointing.inference_export():
            return super().push_to_hub(*args, **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """Loads a checkpoint, or an inference export (whose distill teacher is read when training starts)."""
        if not checkpointing.is_inference_export(model_file):
            return super()._load_as_safetensor(model, model_file, map_location, strict)
        model._teacher_pending = checkpointing.load_inference_export(model, model_file, map_location)
        return model
