"""The contrast of the policy: quality conditions, the generator's implicit reward f(s, a), its contrastive loss, the
critic's loss, the decoding scores and the reward logs.

The policy owns the networks (generator, EMA, teacher, reference, critic) and passes them in; `Contrast` holds only
the config and the noise schedule, so everything here is a function of its arguments.
"""

import torch
from torch import Tensor

from lerobot_contrastive.policy import decoding
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.distributed import gather_negatives
from lerobot_contrastive.policy.karras import KarrasSchedule
from lerobot_contrastive.policy.losses import implicit_reward, infonce_loss, quality_contrastive_loss, weighted_sq_error


def fixed_condition(config: ContrastiveConsistencyConfig, quality: float, batch_size: int, device) -> Tensor:
    """(quality, 1) for every sample, (B, 2): 1 = the "expert", 0 = the "amateur"; zeros when unconditioned."""
    if not config.uses_quality_condition:
        return torch.zeros(batch_size, 2, device=device)
    return torch.tensor([quality, 1.0], device=device).expand(batch_size, 2)


def training_condition(
    config: ContrastiveConsistencyConfig, quality: Tensor | None, batch_size: int, device, training: bool
) -> Tensor:
    """Training condition: (q, present) pairs, (B, 2); in training mode the quality is dropped (present = 0, the
    unconditional branch) with probability `label_dropout`."""
    if quality is None or not config.uses_quality_condition:
        return torch.zeros(batch_size, 2, device=device)
    present = torch.ones(batch_size, device=device)
    if training:
        present = (torch.rand(batch_size, device=device) >= config.contrastive.label_dropout).float()
    return torch.stack([quality * present, present], dim=-1)


class Contrast:
    """The contrastive objective and decoding scores of one policy config (networks are arguments)."""

    def __init__(self, config: ContrastiveConsistencyConfig, schedule: KarrasSchedule):
        self.config = config
        self.schedule = schedule

    def generator_loss(
        self, generator: torch.nn.Module, reference: torch.nn.Module, obs: Tensor, x0: Tensor, quality: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The contrastive loss on the generator's own implicit reward f(s_i, a), per sample (B,).

        Candidates of observation s_i: its own chunk a_i (column 0) and the chunks of the next
        `generator_negatives` samples of the (shuffled) batch. Returns the loss (B,), whether f ranks a_i first
        (B,) and f (B, M).
        """
        config = self.config
        b = x0.shape[0]
        m = min(1 + config.contrastive.generator_negatives, b)
        index = (torch.arange(b, device=x0.device)[:, None] + torch.arange(m, device=x0.device)) % b
        sigma = self.schedule.sample_training_sigmas(b, config.p_mean, config.p_std, x0.device)
        sigma = sigma.clamp(max=config.contrastive.max_sigma)
        reward = self.implicit_reward(generator, reference, obs, x0[index], sigma, one_step=config.stage == "distill")
        accuracy = (reward.argmax(dim=1) == 0).float()
        positive = torch.zeros(b, dtype=torch.long, device=x0.device)
        if config.contrastive.mode == "infonce":
            return infonce_loss(reward, positive), accuracy, reward
        return quality_contrastive_loss(reward, quality, positive), accuracy, reward

    def implicit_reward(
        self,
        network: torch.nn.Module,
        reference: torch.nn.Module,
        obs: Tensor,
        chunks: Tensor,
        sigma: Tensor,
        one_step: bool,
    ) -> Tensor:
        """Bounded implicit reward f(s_i, a) of `network` against `reference`, (B, M), for chunks (B, M, H, A).

        Every candidate is noised at the observation's sigma (B,) with one shared noise draw, and reconstructed
        under the "expert" condition, with the head that samples: the EDM denoiser g(x, sigma, sigma) of a teacher,
        or the one-step head g(x, sigma, sigma_min) of a student (`one_step`). The "amateur" reference is `network`
        itself under the "bad" condition.
        """
        config = self.config
        b, m = chunks.shape[:2]
        clean = chunks.flatten(0, 1)
        sig = sigma.repeat_interleave(m)
        noise = torch.randn(b, 1, *chunks.shape[2:], device=chunks.device).expand_as(chunks).flatten(0, 1)
        x_t = clean + sig.reshape(-1, 1, 1) * noise
        head = torch.full_like(sig, config.sigma_min) if one_step else sig
        obs_m = obs.repeat_interleave(m, dim=0)
        expert = fixed_condition(config, 1.0, b * m, obs.device)
        if config.contrastive.reference == "amateur":
            condition = fixed_condition(config, 0.0, b * m, obs.device)
        else:
            condition = expert
        if reference is network and not torch.is_grad_enabled():  # decoding: expert and amateur in one pass
            both = network(x_t.repeat(2, 1, 1), sig.repeat(2), head.repeat(2), obs_m.repeat(2, 1),
                           torch.cat([expert, condition]))  # fmt: skip
            errors = weighted_sq_error(both, clean.repeat(2, 1, 1), sig.repeat(2), self.schedule)
            error, reference_error = errors.chunk(2)
        else:
            error = weighted_sq_error(network(x_t, sig, head, obs_m, expert), clean, sig, self.schedule)
            with torch.no_grad():
                reference_out = reference(x_t, sig, head, obs_m, condition)
            reference_error = weighted_sq_error(reference_out, clean, sig, self.schedule)
        contrastive = config.contrastive
        return implicit_reward(error, reference_error, contrastive.beta, contrastive.reward_bound).reshape(b, m)

    def critic_loss(
        self, critic: torch.nn.Module, obs: Tensor, x0: Tensor, quality: Tensor | None, sampled: Tensor | None
    ) -> tuple[Tensor, Tensor]:
        """Contrastive critic loss per sample (B,) over candidates = the batch's chunks (+ `sampled` generator chunks
        (B, S, H, A)). Also returns, per sample, whether f ranks the sample's own chunk first (1) or not (0)."""
        b = x0.shape[0]
        pool, _ = gather_negatives(x0, local_first=True)  # (world * B, H, A): every process's chunks, own first
        candidates = pool.unsqueeze(0).expand(b, *pool.shape)  # (B, world * B, H, A): s_i with every a_j
        if sampled is not None:
            candidates = torch.cat([candidates, sampled], dim=1)
        logits = critic(obs, candidates)
        accuracy = (logits.argmax(dim=1) == torch.arange(b, device=x0.device)).float()
        if self.config.contrastive.mode == "infonce":
            return infonce_loss(logits), accuracy
        return quality_contrastive_loss(logits, quality), accuracy

    def decoding_scores(
        self,
        critic: torch.nn.Module | None,
        network: torch.nn.Module,
        reference: torch.nn.Module,
        obs: Tensor,
        candidates: Tensor,
        one_step: bool,
    ) -> Tensor:
        """Decoding score of each candidate (B, N, H, A) -> (B, N), higher is better: the critic's f, the implicit
        reward of `network` against `reference` at `decoding.generator_sigma`, or both standardised and summed."""
        kind = self.config.decoding.score
        if kind == "critic":
            return critic(obs, candidates)
        sigma = torch.full((obs.shape[0],), self.config.decoding.generator_sigma, device=obs.device)
        generator = self.implicit_reward(network, reference, obs, candidates, sigma, one_step)
        if kind == "generator":
            return generator
        return decoding.standardise(critic(obs, candidates)) + decoding.standardise(generator)


def reward_logs(reward: Tensor, quality: Tensor | None) -> dict[str, float]:
    """Mean implicit reward of the samples' own chunks, overall and (with labels) for good and bad ones."""
    own = reward[:, 0].detach()
    logs = {"reward_own": own.mean().item()}
    if reward.shape[1] > 1:
        logs["reward_gap"] = (own - reward[:, 1:].detach().mean(1)).mean().item()
    if quality is not None:
        good = quality >= 0.5
        for name, mask in (("reward_good", good), ("reward_bad", ~good)):
            if mask.any():
                logs[name] = own[mask].mean().item()
    return logs
