"""The contrast of the policy: quality conditions, the generator's implicit reward f(s, a) against its reference,
its contrastive loss over batch or same-state negatives, the critic's loss, the decoding scores, the reward logs and
guidance by the "bad" condition.

The model (policy/model.py) owns the networks (generator, EMA, teacher, reference, critic) and passes them in, as
policy/scoring_choice.py picks them; `Contrast` holds only the config and the noise schedule, so everything here is
a function of its arguments.
"""

from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_contrastive.annotation.labels import GOOD_THRESHOLD
from lerobot_contrastive.policy import decoding
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.distributed import gather_negatives
from lerobot_contrastive.policy.karras import Denoiser, KarrasSchedule
from lerobot_contrastive.policy.losses import (
    implicit_reward,
    quality_contrastive_loss,
    same_state_contrastive_loss,
    weighted_sq_error,
)
from lerobot_contrastive.policy.negatives import noised_chunks


@dataclass(frozen=True)
class Head:
    """A network and the head it is queried with: the one-step head g(x, sigma, sigma_min) of a student
    (`one_step`), or the EDM denoiser g(x, sigma, sigma) a teacher is trained as."""

    network: torch.nn.Module
    one_step: bool = False

    def __call__(self, x: Tensor, sigma: Tensor, obs: Tensor, condition: Tensor) -> Tensor:
        s = torch.full_like(sigma, self.network.schedule.sigma_min) if self.one_step else sigma
        return self.network(x, sigma, s, obs, condition)


def fixed_condition(config: ContrastiveConsistencyConfig, quality: float, batch_size: int, device) -> Tensor:
    """(quality, 1) for every sample, (B, 2): 1 = the "expert", 0 = the "amateur"; zeros when unconditioned."""
    if not config.uses_quality_condition:
        return torch.zeros(batch_size, 2, device=device)
    return torch.tensor([quality, 1.0], device=device).expand(batch_size, 2)


def reference_condition(config: ContrastiveConsistencyConfig, batch_size: int, device) -> Tensor:
    """The condition the reference is queried under, (B, 2): "bad" (amateur), dropped (unconditional), else expert."""
    reference = config.contrastive.reference
    if reference == "unconditional":
        return torch.zeros(batch_size, 2, device=device)
    return fixed_condition(config, 0.0 if reference == "amateur" else 1.0, batch_size, device)


def guided_denoiser(
    config: ContrastiveConsistencyConfig, network: torch.nn.Module, obs: Tensor, weight: float, quality: float = 1.0
) -> Denoiser:
    """D(x, sigma) = D(x, sigma | good) + w (D(x, sigma | good) - D(x, sigma | bad)) of the EDM denoiser `network`
    for observations obs (B, D), "good" = `quality`, "bad" = 0; both branches in one batched pass; under
    `ambient_guidance` w acts only at sigma < ambient_sigma_min, where the bad branch is trained. w = 0: the plain
    D(x, sigma | quality) (unconditioned when the generator is)."""
    b = obs.shape[0]
    good = fixed_condition(config, quality, b, obs.device)
    if weight == 0:
        return lambda x, sigma: network(x, sigma, sigma, obs, good)
    both = torch.cat([good, fixed_condition(config, 0.0, b, obs.device)])
    obs2 = obs.repeat(2, 1)
    below = config.guidance_sigma_bound

    def denoiser(x: Tensor, sigma: Tensor) -> Tensor:
        d_good, d_bad = network(x.repeat(2, 1, 1), sigma.repeat(2), sigma.repeat(2), obs2, both).chunk(2)
        w = weight if below is None else weight * (sigma < below).to(x.dtype).reshape(-1, 1, 1)
        return d_good + w * (d_good - d_bad)

    return denoiser


def sample_weights(config: ContrastiveConsistencyConfig, quality: Tensor | None) -> Tensor | None:
    """`quality_weighted_loss`'s weights of the imitation terms, (B,): each sample's quality floored at
    `min_sample_weight`, divided by their batch mean, so the weighted terms average sum(w l) / sum(w) and a weight
    means the same thing at any mix of good and bad samples (without the division the terms would shrink with the
    good fraction while the contrast does not). None when off."""
    if quality is None or not config.contrastive.quality_weighted_loss:
        return None
    weights = quality.clamp_min(config.contrastive.min_sample_weight)
    return weights / weights.mean()


def ambient_weight(config: ContrastiveConsistencyConfig, sigma: Tensor, quality: Tensor | None,
                   condition: Tensor | None = None) -> Tensor | float:  # fmt: skip
    """The ambient baseline's per-sample weight at noise level sigma (B,): 0 for a bad-labelled sample (quality
    < GOOD_THRESHOLD) outside [ambient_sigma_min, inf) and (-inf, ambient_sigma_max_low], else 1; 1.0 when off.
    Under `ambient_guidance` a teacher's conditioned bad sample (its `condition` (B, 2) present) trains at every
    sigma (below ambient_sigma_min its "bad" branch, see `ambient_condition`)."""
    c = config.contrastive
    if c.ambient_sigma_min is None or quality is None:
        return 1.0
    keep = sigma >= c.ambient_sigma_min
    if c.ambient_guidance and config.stage == "teacher" and condition is not None:
        keep = keep | (condition[:, 1] > 0)
    if c.ambient_sigma_max_low is not None:
        keep = keep | (sigma <= c.ambient_sigma_max_low)
    return torch.where(quality >= GOOD_THRESHOLD, torch.ones_like(sigma), keep.float())


def ambient_condition(config: ContrastiveConsistencyConfig, condition: Tensor, sigma: Tensor,
                      quality: Tensor | None) -> Tensor:  # fmt: skip
    """The training condition (B, 2) at noise levels sigma (B,) under `ambient_guidance`: a bad-labelled sample
    whose condition is present trains the "good" branch at sigma >= ambient_sigma_min (the ambient use of it) and
    keeps its own below; `condition` unchanged otherwise (and for dropped conditions)."""
    c = config.contrastive
    if not c.ambient_guidance or quality is None:
        return condition
    as_good = (quality < GOOD_THRESHOLD) & (sigma >= c.ambient_sigma_min) & (condition[:, 1] > 0)
    return torch.where(as_good[:, None], torch.ones_like(condition), condition)


def ambient_sigmas(config: ContrastiveConsistencyConfig, schedule: KarrasSchedule, sigma: Tensor,
                   quality: Tensor | None) -> Tensor:  # fmt: skip
    """The denoising loss's sigmas (B,) with, under `ambient_sigmas="in_range"`, each bad-labelled sample's redrawn
    from the training log-normal restricted to [ambient_sigma_min, sigma_max] (so `ambient_weight` keeps it);
    `sigma` unchanged otherwise."""
    c = config.contrastive
    if c.ambient_sigmas != "in_range" or quality is None:
        return sigma
    in_range = schedule.sample_sigmas_in(sigma.shape[0], config.p_mean, config.p_std, c.ambient_sigma_min,
                                         schedule.sigma_max, sigma.device)  # fmt: skip
    return torch.where(quality < GOOD_THRESHOLD, in_range, sigma)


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
        self, scored: Head, reference: Head, obs: Tensor, x0: Tensor, quality: Tensor | None, neighbours: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The contrastive loss on the generator's own implicit reward f(s_i, a), per sample (B,).

        Candidates of observation s_i (`candidates`): its own chunk a_i (column 0) and `generator_negatives`
        negatives; sigma log-normal in [min_sigma, max_sigma]. `neighbours` (B, K, H, A): the nearest bad chunks
        (negatives=neighbours). Returns the loss (B,), whether f orders a_i against its negatives as the label asks
        (B,, see `ordering_accuracy`) and f (B, M).
        """
        config, c = self.config, self.config.contrastive
        chunks = self.candidates(x0, neighbours)
        sigma = self.schedule.sample_sigmas_in(x0.shape[0], config.p_mean, config.p_std, c.min_sigma, c.max_sigma,
                                               x0.device)  # fmt: skip
        reward = self.implicit_reward(scored, reference, obs, chunks, sigma)
        positive = torch.zeros(x0.shape[0], dtype=torch.long, device=x0.device)
        target = torch.ones_like(reward[:, 0]) if quality is None or c.mode == "infonce" else quality
        if c.negatives == "batch":
            loss = quality_contrastive_loss(reward, target, positive)
        else:
            loss = same_state_contrastive_loss(reward, target)
        return loss, ordering_accuracy(reward, positive, _labels(config, quality)), reward

    def candidates(self, x0: Tensor, neighbours: Tensor | None) -> Tensor:
        """The own chunk and its negatives, (B, H, A) -> (B, M, H, A) (see `ContrastiveConfig.negatives`)."""
        c = self.config.contrastive
        if c.negatives == "batch":
            b = x0.shape[0]
            m = min(1 + c.generator_negatives, b)
            return x0[(torch.arange(b, device=x0.device)[:, None] + torch.arange(m, device=x0.device)) % b]
        if c.negatives == "noised":
            negatives = noised_chunks(x0, c.generator_negatives, c.negative_noise, c.negative_noise_std)
        else:
            negatives = neighbours
        return torch.cat([x0.unsqueeze(1), negatives.to(x0)], dim=1)

    def implicit_reward(self, scored: Head, reference: Head, obs: Tensor, chunks: Tensor, sigma: Tensor) -> Tensor:
        """Bounded implicit reward f(s_i, a) of `scored` against `reference`, (B, M), for chunks (B, M, H, A).

        Every candidate is noised at the observation's sigma (B,) with one noise draw shared by its candidates, and
        reconstructed by `scored` under the "expert" condition with the head that samples, and by `reference` under
        `reference_condition` with its own head (a teacher-stage network: its denoiser head, in distribution).
        """
        config = self.config
        b, m = chunks.shape[:2]
        clean = chunks.flatten(0, 1)
        sig = sigma.repeat_interleave(m)
        noise = torch.randn(b, 1, *chunks.shape[2:], device=chunks.device).expand_as(chunks).flatten(0, 1)
        x_t = clean + sig.reshape(-1, 1, 1) * noise
        obs_m = obs.repeat_interleave(m, dim=0)
        expert = fixed_condition(config, 1.0, b * m, obs.device)
        condition = reference_condition(config, b * m, obs.device)
        if reference == scored and not torch.is_grad_enabled():  # decoding: expert and reference in one pass
            both = scored(x_t.repeat(2, 1, 1), sig.repeat(2), obs_m.repeat(2, 1), torch.cat([expert, condition]))
            errors = weighted_sq_error(both, clean.repeat(2, 1, 1), sig.repeat(2), self.schedule)
            error, reference_error = errors.chunk(2)
        else:
            error = weighted_sq_error(scored(x_t, sig, obs_m, expert), clean, sig, self.schedule)
            with torch.no_grad():
                reference_error = weighted_sq_error(reference(x_t, sig, obs_m, condition), clean, sig, self.schedule)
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
        positive = torch.arange(b, device=x0.device)
        accuracy = ordering_accuracy(logits, positive, _labels(self.config, quality))
        if self.config.contrastive.mode == "infonce":
            quality = torch.ones(b, device=x0.device)
        return quality_contrastive_loss(logits, quality, positive), accuracy

    def decoding_scores(
        self, critic: torch.nn.Module | None, scored: Head, reference: Head, obs: Tensor, candidates: Tensor
    ) -> Tensor:
        """Decoding score of each candidate (B, N, H, A) -> (B, N), higher is better: the critic's f, the implicit
        reward of `scored` against `reference` at `decoding.generator_sigma` averaged over `decoding.score_draws`
        noise draws (one batched pass), or both standardised and summed."""
        d = self.config.decoding
        if d.score == "critic":
            return critic(obs, candidates)
        b, n, k = obs.shape[0], candidates.shape[1], d.score_draws
        sigma = torch.full((k * b,), d.generator_sigma, device=obs.device)
        rewards = self.implicit_reward(scored, reference, obs.repeat(k, 1), candidates.repeat(k, 1, 1, 1), sigma)
        generator = rewards.reshape(k, b, n).mean(dim=0)
        if d.score == "generator":
            return generator
        return decoding.standardise(critic(obs, candidates)) + decoding.standardise(generator)


def _labels(config: ContrastiveConsistencyConfig, quality: Tensor | None) -> Tensor | None:
    """Whether each sample is labelled good (quality >= GOOD_THRESHOLD), (B,) bool; None when the mode reads no
    labels. `quality` is what the mode reads (`config.quality_feature`), as for the ambient baseline, the logs and
    the index of neighbour negatives (policy/negatives.py): one split into good and bad."""
    return None if quality is None or config.contrastive.mode == "infonce" else quality >= GOOD_THRESHOLD


def ordering_accuracy(logits: Tensor, positive: Tensor, good: Tensor | None) -> Tensor:
    """1 where f orders the own chunk against every other candidate as the label asks, else 0, (B,): a good own chunk
    (or any, when `good` is None) above all of them, a bad one below all of them. logits (B, M); positive (B,)."""
    own = logits.gather(1, positive[:, None]).squeeze(1)
    is_own = torch.zeros_like(logits, dtype=torch.bool).scatter_(1, positive[:, None], True)
    above = own > logits.masked_fill(is_own, float("-inf")).max(dim=1).values
    if good is None:
        return above.float()
    below = own < logits.masked_fill(is_own, float("inf")).min(dim=1).values
    return torch.where(good, above, below).float()


def reward_logs(reward: Tensor, accuracy: Tensor, quality: Tensor | None) -> dict[str, float]:
    """The implicit reward of the own chunks (`reward_own`, and `reward_good` / `reward_bad` with labels), the gap
    own - mean negative signed by the label (`reward_gap`: > 0 when ordered as asked, for good and bad samples alike)
    and `generator_contrast_accuracy` per label (`_good` / `_bad`). reward (B, M), accuracy (B,), quality (B,)."""
    reward = reward.detach()
    own = reward[:, 0]
    logs = {"reward_own": own.mean().item()}
    good = torch.ones_like(own, dtype=torch.bool) if quality is None else quality >= GOOD_THRESHOLD
    sign = good.float() * 2 - 1
    gap = sign * (own - reward[:, 1:].mean(1)) if reward.shape[1] > 1 else None
    if gap is not None:
        logs["reward_gap"] = gap.mean().item()
    if quality is None:
        return logs
    for label, mask in (("good", good), ("bad", ~good)):
        if mask.any():
            logs[f"reward_{label}"] = own[mask].mean().item()
            logs[f"generator_contrast_accuracy_{label}"] = accuracy[mask].mean().item()
            if gap is not None:
                logs[f"reward_gap_{label}"] = gap[mask].mean().item()
    return logs
