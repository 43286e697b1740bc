"""Observations -> the flat (B, obs_dim) conditioning of the generator and the critic.

State vectors (`observation.state`, `observation.environment_state`) are used as they are; each camera
(`observation.image`, `observation.images.<name>`) goes through LeRobot's own `DiffusionRgbEncoder`
(torchvision ResNet + spatial softmax; random crop in training, centre crop in eval), shared by all cameras
or one per camera. The features are concatenated per observation step in LeRobot Diffusion Policy's order
(state, cameras, environment state) and flattened over the `n_obs_steps` steps, so a state-only
observation gives exactly torch.cat([state, env_state], -1).flatten(1).
"""

from types import SimpleNamespace

import torch
from lerobot.configs.types import FeatureType
from lerobot.policies.diffusion.modeling_diffusion import DiffusionRgbEncoder
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE
from torch import Tensor, nn

from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig


def _rgb_encoder(config: ContrastiveConsistencyConfig, image_shape: tuple[int, ...], pretrained: bool):
    """LeRobot's DiffusionRgbEncoder from our config's fields of the same names (it reads only these)."""
    fields = SimpleNamespace(
        resize_shape=None,
        crop_shape=config.crop_shape,
        crop_is_random=config.crop_is_random,
        vision_backbone=config.vision_backbone,
        pretrained_backbone_weights=config.pretrained_backbone_weights if pretrained else None,
        use_group_norm=config.use_group_norm,
        spatial_softmax_num_keypoints=config.spatial_softmax_num_keypoints,
        image_features={"image": SimpleNamespace(shape=image_shape)},
    )
    return DiffusionRgbEncoder(fields)


class ObservationEncoder(nn.Module):
    """(B, n_obs, ...) observation tensors -> (B, n_obs_steps * feature_dim) conditioning.

    pretrained: load `pretrained_backbone_weights` into the backbone (False when the weights will be
    overwritten anyway: a checkpoint being loaded, or a student warm-started from its teacher).
    """

    def __init__(self, config: ContrastiveConsistencyConfig, pretrained: bool = True):
        super().__init__()
        features = config.input_features
        self.state_keys = [key for key in (OBS_STATE, OBS_ENV_STATE) if key in features]
        self.image_keys = [key for key, ft in features.items() if ft.type is FeatureType.VISUAL]
        self.separate = config.use_separate_rgb_encoder_per_camera
        self.rgb_encoders = nn.ModuleList()
        if self.image_keys:
            shape = tuple(features[self.image_keys[0]].shape)
            count = len(self.image_keys) if self.separate else 1
            self.rgb_encoders.extend(_rgb_encoder(config, shape, pretrained) for _ in range(count))
        per_camera = self.rgb_encoders[0].feature_dim if self.image_keys else 0
        step_dim = sum(features[key].shape[0] for key in self.state_keys) + per_camera * len(self.image_keys)
        self.output_dim = config.n_obs_steps * step_dim

    def freeze(self) -> None:
        """No gradients, and BatchNorm statistics (use_group_norm=false) kept fixed in training mode too."""
        self.frozen = True
        self.requires_grad_(False)
        self.train(self.training)

    def train(self, mode: bool = True):
        super().train(mode)
        if getattr(self, "frozen", False):
            for module in self.modules():
                if isinstance(module, nn.modules.batchnorm._BatchNorm):
                    module.eval()
        return self

    @property
    def keys(self) -> list[str]:
        """The batch keys read, each (B, n_obs, D) for vectors or (B, n_obs, C, H, W) for cameras."""
        return self.state_keys + self.image_keys

    def _image_features(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, S, C, H, W) per camera -> (B, S, cameras * feature_dim)."""
        images = torch.stack([batch[key] for key in self.image_keys], dim=2)  # (B, S, N, C, H, W)
        b, s, n = images.shape[:3]
        if self.separate:
            per_camera = [enc(images[:, :, i].flatten(0, 1)) for i, enc in enumerate(self.rgb_encoders)]
            return torch.stack(per_camera, dim=1).reshape(b, s, -1)  # (B*S, N, F) -> (B, S, N*F)
        return self.rgb_encoders[0](images.flatten(0, 2)).reshape(b, s, -1)

    def forward(self, batch: dict[str, Tensor]) -> Tensor:
        parts = [batch[key] for key in self.state_keys if key == OBS_STATE]
        if self.image_keys:
            parts.append(self._image_features(batch))
        parts += [batch[key] for key in self.state_keys if key == OBS_ENV_STATE]
        return torch.cat(parts, dim=-1).flatten(1)
