"""Random-weight policies on dummy Push-T batches, for the benchmarks.

Observations are state + keypoints (`images=False`) or, as the hub's lerobot/pusht, a 96x96 camera + state
(`images=True`) through the same LeRobot vision encoder in both policies (`VISION`).
Used by `benchmarks/latency.py`, `benchmarks/train_throughput.py` and `benchmarks/image_policy.py`. Weights are
random (timing does not depend on them); the distill stage is built as if loaded from a checkpoint, so it needs no teacher.
"""

import torch
from accelerate import Accelerator
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
from lerobot.scripts.lerobot_train import update_policy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE
from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

from lerobot_contrastive.policy import checkpointing
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy

# U-Net sizes shared by both policies: the plugin's CPU default and its GPU profile.
UNET_SIZES = {
    "cpu": {"down_dims": (64, 128, 256), "diffusion_step_embed_dim": 64, "kernel_size": 5, "n_groups": 8},
    "gpu": {"down_dims": (256, 512, 1024), "diffusion_step_embed_dim": 128, "kernel_size": 5, "n_groups": 8},
}
# Chunk structure shared by both policies (the plugin's defaults).
CHUNK = {"n_obs_steps": 2, "horizon": 16, "n_action_steps": 8}
STATE_DIM, ENV_DIM, ACTION_DIM = 2, 16, 2
IMAGE_SHAPE = (3, 96, 96)
# Vision settings shared by both policies (same field names in both configs): LeRobot diffusion's Push-T
# defaults except pretrained weights (off: torchvision downloads them).
VISION = {"vision_backbone": "resnet18", "crop_shape": (84, 84), "crop_is_random": True,
          "pretrained_backbone_weights": None, "use_group_norm": True, "spatial_softmax_num_keypoints": 32}  # fmt: skip


def _features(images: bool = False) -> dict:
    second = (OBS_IMAGE, PolicyFeature(FeatureType.VISUAL, IMAGE_SHAPE)) if images else (
        OBS_ENV_STATE, PolicyFeature(FeatureType.ENV, (ENV_DIM,)))  # fmt: skip
    return {
        "input_features": {OBS_STATE: PolicyFeature(FeatureType.STATE, (STATE_DIM,)), second[0]: second[1]},
        "output_features": {ACTION: PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
    }


def contrastive_policy(size: str, images: bool = False, **overrides) -> ContrastiveConsistencyPolicy:
    """The plugin's policy at U-Net `size` ("cpu"|"gpu") with config `overrides` (e.g. stage, decoding, or the
    U-Net's own `down_dims`)."""
    torch.manual_seed(0)
    vision = VISION if images else {}
    config = ContrastiveConsistencyConfig(
        device="cpu", **{**UNET_SIZES[size], **CHUNK, **_features(images), **vision, **overrides}
    )
    with checkpointing.loading_checkpoint():
        return ContrastiveConsistencyPolicy(config)


def diffusion_policy(size: str, scheduler: str = "DDPM", steps: int = 100, images: bool = False) -> DiffusionPolicy:
    """LeRobot's Diffusion Policy at the same U-Net `size` (and vision encoder), sampling with `steps` of `scheduler`."""
    torch.manual_seed(0)
    vision = VISION if images else {}
    config = DiffusionConfig(
        device="cpu", **UNET_SIZES[size], **CHUNK, **_features(images), **vision, noise_scheduler_type=scheduler,
        num_inference_steps=steps,
    )  # fmt: skip
    return DiffusionPolicy(config)


def dummy_batch(batch_size: int, with_action: bool = False, images: bool = False) -> dict[str, torch.Tensor]:
    """A normalised batch with the shapes lerobot-train / the env feed the policies."""
    g = torch.Generator().manual_seed(0)
    n_obs, horizon = CHUNK["n_obs_steps"], CHUNK["horizon"]
    batch = {OBS_STATE: torch.rand(batch_size, n_obs, STATE_DIM, generator=g) * 2 - 1}
    if images:
        batch[OBS_IMAGE] = torch.randn(batch_size, n_obs, *IMAGE_SHAPE, generator=g)
    else:
        batch[OBS_ENV_STATE] = torch.rand(batch_size, n_obs, ENV_DIM, generator=g) * 2 - 1
    if with_action:
        batch[ACTION] = torch.rand(batch_size, horizon, ACTION_DIM, generator=g) * 2 - 1
        batch["action_is_pad"] = torch.zeros(batch_size, horizon, dtype=torch.bool)
        batch["quality.label"] = (torch.arange(batch_size) % 2).float()
        batch["quality.score"] = torch.rand(batch_size, generator=g)
    return batch


def training_step(policy, batch: dict, accelerator: Accelerator, bf16: bool = False):
    """One lerobot-train `update_policy` call on `batch` with the policy's own optimizer preset.

    bf16: inside `torch.autocast("cpu", torch.bfloat16)`, what lerobot-train's Accelerator does on CPU with
    `--policy.use_amp=true` (Accelerate's state is one per process, so it is entered here instead)."""
    preset = policy.config.get_optimizer_preset()
    optimizer = preset.build(policy.get_optim_params())
    meters = {name: AverageMeter(name) for name in ("loss", "grad_norm", "lr", "update_s")}
    tracker = MetricsTracker(len(batch["action"]), 1, 1, meters, accelerator=accelerator)

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            return update_policy(tracker, policy, batch, optimizer, preset.grad_clip_norm, accelerator)

    return step
