"""Builders shared by the policy tests: configs, policies and batches without any dataset."""

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_contrastive.policy.configuration_contrastive_consistency import (
    ContrastiveConfig,
    ContrastiveConsistencyConfig,
    DecodingConfig,
)
from lerobot_contrastive.policy import checkpointing
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy

STATE_DIM, ENV_DIM, ACTION_DIM = 2, 16, 2


def features() -> tuple[dict, dict]:
    inputs = {
        "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
        "observation.environment_state": PolicyFeature(FeatureType.ENV, (ENV_DIM,)),
    }
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}


def make_config(mode: str = "off", num_candidates: int = 1, score: str | None = None, inputs=None, **kwargs):
    """A small CPU config (tiny U-Net) so each test runs in well under a second; `inputs` replaces features()."""
    default_inputs, outputs = features()
    inputs = default_inputs if inputs is None else inputs
    contrastive = ContrastiveConfig(mode=mode, critic_hidden_dims=(32,), **kwargs.pop("contrastive", {}))
    kwargs = {
        "down_dims": (16, 32),
        "diffusion_step_embed_dim": 16,
        "n_groups": 4,
        "noise_samples_per_item": 2,
    } | kwargs
    return ContrastiveConsistencyConfig(
        input_features=inputs, output_features=outputs, device="cpu", contrastive=contrastive,
        decoding=DecodingConfig(num_candidates=num_candidates, score=score), **kwargs,
    )  # fmt: skip


def make_policy(stage: str = "teacher", **kwargs) -> ContrastiveConsistencyPolicy:
    """A policy with random weights; a distill policy is built as if loaded from a checkpoint (no teacher)."""
    torch.manual_seed(0)
    config = make_config(stage=stage, **kwargs)
    if stage != "distill":
        return ContrastiveConsistencyPolicy(config)
    with checkpointing.loading_checkpoint():
        return ContrastiveConsistencyPolicy(config)


def make_batch(batch_size: int = 8, seed: int = 0, horizon: int = 16, n_obs: int = 2) -> dict[str, torch.Tensor]:
    """A normalised training batch with quality labels (half good)."""
    g = torch.Generator().manual_seed(seed)
    return {
        "observation.state": torch.rand(batch_size, n_obs, STATE_DIM, generator=g) * 2 - 1,
        "observation.environment_state": torch.rand(batch_size, n_obs, ENV_DIM, generator=g) * 2 - 1,
        "action": torch.rand(batch_size, horizon, ACTION_DIM, generator=g) * 2 - 1,
        "quality.label": (torch.arange(batch_size) % 2).float(),
        "quality.score": torch.linspace(0, 1, batch_size),
        "quality.strength": torch.linspace(1, 0, batch_size),
    }


def train_on_bad_chunks(contrastive: dict, steps: int) -> dict[str, float]:
    """A tiny binary policy trained with Adam (lr 1e-3) for `steps` steps on one batch of 8 chunks all labelled bad,
    with `contrastive` overrides; its DSM loss and own-chunk reward f afterwards (mean of 4 seeded evaluations)."""
    torch.manual_seed(0)
    policy = make_policy(mode="binary", contrastive=contrastive)
    batch = make_batch(8)
    batch["quality.label"] = torch.zeros(8)
    optimizer = torch.optim.Adam(policy.model.generator.parameters(), lr=1e-3)
    for _ in range(steps):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        policy.update()
    policy.eval()
    torch.manual_seed(5)
    obs = policy.model.observation(batch)
    with torch.no_grad():  # the reward is read directly: with generator_weight 0 the forward pass skips the contrast
        dsm = [policy.forward(batch)[1]["dsm_loss"] for _ in range(4)]
        own = [policy.model.generator_contrast_loss(obs, batch["action"], batch["quality.label"])[2][:, 0].mean().item()
               for _ in range(4)]  # fmt: skip
    return {"dsm_loss": sum(dsm) / len(dsm), "reward_own": sum(own) / len(own)}
