"""Networks of the policy: the conditional denoiser g(x_t, t, s | obs, quality) and the critic f(s, a)."""

import torch
from lerobot.policies.diffusion.modeling_diffusion import DiffusionConditionalUnet1d, DiffusionSinusoidalPosEmb
from torch import Tensor, nn

from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.karras import KarrasSchedule

# The U-Net's sinusoidal time embedding expects DDPM-like timesteps (0..1000); c_noise = log(sigma)/4 lies
# in about [-1, 1.1], so it is scaled to the same range.
TIME_EMBED_SCALE = 1000.0


def _time_mlp(dim: int) -> nn.Sequential:
    return nn.Sequential(DiffusionSinusoidalPosEmb(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim))


class ConditionalDenoiser(nn.Module):
    """g_theta(x_t, t, s | obs, quality): an x_0 estimate of an action chunk with EDM preconditioning.

    LeRobot's Diffusion Policy U-Net embeds the noise level t itself; the CTM target time s and the quality
    condition are embedded here and appended to its global (FiLM) conditioning. For the teacher s = t.
    """

    def __init__(self, config: ContrastiveConsistencyConfig, obs_dim: int, schedule: KarrasSchedule):
        super().__init__()
        self.schedule = schedule
        embed = config.diffusion_step_embed_dim
        self.s_encoder = _time_mlp(embed)
        # Quality condition: (q, present); present = 0 is the unconditional (dropped) branch.
        self.quality_encoder = nn.Sequential(nn.Linear(2, embed), nn.Mish(), nn.Linear(embed, embed))
        self.unet = DiffusionConditionalUnet1d(config, global_cond_dim=obs_dim + 2 * embed)

    def forward(self, x_t: Tensor, t: Tensor, s: Tensor, obs: Tensor, quality: Tensor) -> Tensor:
        """x_t: (B, H, A) noisy normalised chunk; t, s: (B,) sigmas; obs: (B, obs_dim); quality: (B, 2).

        Returns (B, H, A), the denoised estimate.
        """
        c_skip, c_out = (c.reshape(-1, 1, 1) for c in self.schedule.c_skip_out(t))
        c_in = self.schedule.c_in(t).reshape(-1, 1, 1)
        cond = torch.cat(
            [obs, self.s_encoder(TIME_EMBED_SCALE * self.schedule.c_noise(s)), self.quality_encoder(quality)], dim=-1
        )
        out = self.unet(c_in * x_t, TIME_EMBED_SCALE * self.schedule.c_noise(t), global_cond=cond)
        return c_skip * x_t + c_out * out


class Critic(nn.Module):
    """f_theta(s, a): a scalar score of an action chunk a in observation s (paper eq. 3.5)."""

    def __init__(self, obs_dim: int, chunk_dim: int, hidden_dims: tuple[int, ...]):
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim + chunk_dim
        for hidden in hidden_dims:
            layers += [nn.Linear(width, hidden), nn.LayerNorm(hidden), nn.Mish()]
            width = hidden
        layers.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: Tensor, chunks: Tensor) -> Tensor:
        """obs: (B, obs_dim); chunks: (B, N, H, A) candidates per observation -> scores (B, N)."""
        b, n = chunks.shape[:2]
        pairs = torch.cat([obs.unsqueeze(1).expand(b, n, -1), chunks.flatten(2)], dim=-1)
        return self.net(pairs).squeeze(-1)
