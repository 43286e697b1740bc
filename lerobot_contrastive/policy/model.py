"""ContrastiveConsistencyModel: the networks of the policy, its losses, their EMA and sampling.

Stages (both through stock `lerobot-train`):
  teacher  an EDM denoiser g(x, t, t) trained with the DSM loss (several noise levels per loaded sample);
  distill  a student g(x, t, s) warm-started from the teacher's EMA weights, trained with CTM + DSM against
           the frozen teacher and its own EMA (the CTM target); it maps sigma_max noise to a chunk in one pass.
Both stages keep an exponential moving average (`ema`) of the generator; inference uses it, as Diffusion
Policy and Consistency Policy do.
The teacher stage trains the contrastive loss of `contrastive.mode` on f(s, a) (policy/contrast.py): by default the
generator's own bounded implicit reward (how much better it denoises chunk a given s than its reference does: by
default the same network under the "bad" condition), so that its gradients pull the policy towards good and push it
away from bad demonstrations; optionally a separate MLP critic. The distill stage trains it only with
`contrastive.distill_generator_weight` > 0 (by default 0: the student distils the contrastively trained teacher,
whose f then scores the decoding candidates). Which network scores and which is its reference:
policy/scoring_choice.py. The generator is conditioned on demonstration quality when
`contrastive.label_conditioning` is on.

Observations (state vectors and/or cameras) are encoded ONCE per batch by `observation_encoder`
(policy/observation_encoder.py) and the flat features are shared by the generator, its EMA target, the
teacher and the critic in training (one crop per sample), and by the N decoding candidates at inference.
Who owns the vision weights:
  teacher  `observation_encoder` is trained with the generator (and the critic) by the total loss; its EMA,
           `ema_observation_encoder`, is updated with the generator's EMA and encodes at inference, so the EMA
           generator sees features of the encoder averaged over the same steps as itself.
  distill  the encoder is the teacher's EMA encoder, frozen: the student, its EMA target and the teacher all
           condition on the features the teacher was trained on, so one encoding serves all three and the
           teacher's targets stay exact. The student does not fine-tune the vision weights.
A distill model's `teacher` holds random weights until policy/checkpointing.py loads the teacher (or a checkpoint).
"""

import copy

import torch
from lerobot.utils.constants import ACTION
from torch import Tensor, nn

from lerobot_contrastive.policy import decoding
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.contrast import (
    Contrast,
    Head,
    ambient_condition,
    ambient_sigmas,
    ambient_weight,
    fixed_condition,
    guided_denoiser,
    reference_condition,
    reward_logs,
    sample_weights,
    training_condition,
)
from lerobot_contrastive.policy.karras import Denoiser, KarrasSchedule, ctm_transition, heun_step
from lerobot_contrastive.policy.losses import ctm_loss, dsm_loss, noised
from lerobot_contrastive.policy.negatives import NEGATIVES_KEY
from lerobot_contrastive.policy.networks import ConditionalDenoiser, Critic
from lerobot_contrastive.policy.observation_encoder import ObservationEncoder
from lerobot_contrastive.policy.scoring_choice import Reward, scoring_choice

ANNOTATE_HINT = "annotate the dataset first with `lerobot-contrastive-annotate`"


def frozen_copy(module: nn.Module) -> nn.Module:
    """A copy of `module` without gradients (an EMA, the frozen reference, a student's teacher)."""
    frozen = copy.deepcopy(module)
    frozen.requires_grad_(False)
    return frozen


# Factor on the critic's parameter gradients. lerobot-train clips the norm of every parameter's gradient together
# (optimizer_grad_clip_norm), and unscaled the critic's gradient dominates it (norm ~15-20 against the generator's
# ~2-5 with 10 good demos of 206), so the clip would shrink the generator's steps by the critic's gradient: the
# critic would change how the generator trains. AdamW's step does not depend on a constant scale of a parameter's
# gradient, so the critic learns as it would unscaled. Its gradient into a shared image encoder is not scaled.
CRITIC_GRAD_SCALE = 0.01


def scale_parameter_gradients(module: nn.Module, factor: float) -> None:
    """Multiplies the gradient of each of `module`'s parameters by `factor` as autograd computes it."""
    for parameter in module.parameters():
        parameter.register_hook(lambda grad: grad * factor)


class ContrastiveConsistencyModel(nn.Module):
    """The networks (observation encoder, generator and its EMA, critic, frozen reference or teacher), the training
    loss, the EMA update and the decoding of one chunk. `pretrained_backbone`: load the configured pretrained vision
    weights (a fresh teacher; a checkpoint or a teacher overwrites them)."""

    def __init__(self, config: ContrastiveConsistencyConfig, pretrained_backbone: bool = False):
        super().__init__()
        self.config = config
        self.schedule = KarrasSchedule(
            config.sigma_min, config.sigma_max, config.sigma_data, config.rho, config.num_bins
        )
        self.action_dim = config.action_feature.shape[0]
        self.observation_encoder = ObservationEncoder(config, pretrained=pretrained_backbone)
        obs_dim = self.observation_encoder.output_dim
        self.huber_c = config.huber_c or 0.00054 * (config.horizon * self.action_dim) ** 0.5
        self.generator = ConditionalDenoiser(config, obs_dim, self.schedule)
        self.critic = None
        if config.uses_critic:
            # Initialised on a fork of the random stream: the generator's later draws stay as they are.
            with torch.random.fork_rng(devices=[]):
                self.critic = Critic(obs_dim, config.horizon * self.action_dim, config.contrastive.critic_hidden_dims)
            scale_parameter_gradients(self.critic, CRITIC_GRAD_SCALE)
        self.contrast = Contrast(config, self.schedule)
        self.ema = frozen_copy(self.generator)
        # The "frozen" reference of a teacher: a snapshot of the generator after `reference_warmup_steps` (see update).
        self.reference = frozen_copy(self.generator) if config.uses_frozen_reference else None
        if config.stage == "teacher":
            self.ema_observation_encoder = frozen_copy(self.observation_encoder)
        else:
            self.observation_encoder.freeze()
        self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        if config.stage == "distill":
            self.teacher = frozen_copy(self.generator)
        self.last_decoding: dict[str, Tensor] = {}

    # ----------------------------------------------------------------------------------------------- inputs
    def observation(self, batch: dict[str, Tensor], inference: bool = False) -> Tensor:
        """(B, n_obs, ...) observations -> flat (B, obs_dim) conditioning, computed once per batch.

        Training encodes with the online encoder; inference with a teacher-stage model with its EMA.
        """
        encoder = self.observation_encoder
        if inference and self.config.stage == "teacher":
            encoder = self.ema_observation_encoder
        return encoder(batch)

    def quality(self, batch: dict[str, Tensor]) -> Tensor:
        """Per-sample quality in [0, 1], (B,): the binary label or the continuous score."""
        key = self.config.quality_feature
        if key not in batch:
            raise ValueError(
                f"`contrastive.mode={self.config.contrastive.mode}` needs `{key}` in the batch: {ANNOTATE_HINT}."
            )
        return batch[key].reshape(-1).float()

    # --------------------------------------------------------------------------------------------- training
    def compute_loss(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Total loss (scalar, or (B,) with reduction="none") and each term for lerobot-train's log."""
        config = self.config
        obs = self.observation(batch)
        x0 = batch[ACTION]
        quality = self.quality(batch) if config.uses_labels else None
        terms = self.imitation_terms(obs, x0, quality)
        per_sample = config.dsm_weight * terms["dsm_loss"]
        if "ctm_loss" in terms:
            per_sample = per_sample + config.ctm_weight * terms["ctm_loss"]
        if (weights := sample_weights(config, quality)) is not None:
            per_sample = per_sample * weights

        logs = {}
        if self.trains_generator_contrast():
            terms["generator_contrast_loss"], terms["generator_contrast_accuracy"], reward = (
                self.generator_contrast_loss(obs, x0, quality, self.neighbours(batch))
            )
            per_sample = per_sample + config.generator_contrast_weight * terms["generator_contrast_loss"]
            logs = reward_logs(reward, terms["generator_contrast_accuracy"], quality)
        if self.critic is not None:
            terms["critic_loss"], terms["critic_accuracy"] = self.critic_loss(obs, x0, quality)
            per_sample = per_sample + config.contrastive.critic_weight * terms["critic_loss"]

        logs |= {name: value.mean().item() for name, value in terms.items()}
        if reduction == "none":
            return per_sample, logs
        return per_sample.mean(), logs

    def imitation_terms(self, obs: Tensor, x0: Tensor, quality: Tensor | None) -> dict[str, Tensor]:
        """The DSM loss and, in distillation, the CTM loss, (B,) each, averaged over `noise_samples_per_item` noise
        levels per loaded sample (the batch is repeated); the ambient baseline drops a bad sample's levels outside
        its range (or, `ambient_sigmas="in_range"`, draws its denoising levels inside it).

        Distillation trains each of the student's maps that is read (`distilled_maps`) on every sample, whatever
        its label: the teacher's ODE of a condition is defined at every state. CTM: toward the teacher's ODE of the
        map's condition (the "good" map's guided by `guidance_weight`), the EMA target under the same condition.
        DSM: unguided, on the sample's own condition (its label, or none when dropped), against its data, as the
        teacher was trained (the regression onto the data of a label is that label's denoiser); guided, the good
        map's denoiser is the teacher's guided D(x | good) + w (D(x | good) - D(x | bad)), which has no data of its
        own, so each map regresses onto its teacher denoiser at every sample, consistent with the ODE its CTM
        target solves. The DSM pass and the student's CTM jumps are one generator pass over all inputs."""
        config = self.config
        b, k = x0.shape[0], config.noise_samples_per_item
        cond = training_condition(config, quality, b, x0.device, self.training)
        obs_k, x0_k, cond_k = (v.repeat_interleave(k, dim=0) for v in (obs, x0, cond))
        quality_k = None if quality is None else quality.repeat_interleave(k)

        sigma = self.schedule.sample_training_sigmas(b * k, config.p_mean, config.p_std, x0.device)
        sigma = ambient_sigmas(config, self.schedule, sigma, quality_k)
        cond_k = ambient_condition(config, cond_k, sigma, quality_k)
        x_sigma = noised(x0_k, sigma)
        if config.stage != "distill":
            denoised = self.generator(x_sigma, sigma, sigma, obs_k, cond_k)
            dsm = self._dsm_term(denoised, x0_k, sigma, quality_k, cond_k)
            return {"dsm_loss": dsm.reshape(b, k).mean(1)}
        n, maps = b * k, self.distilled_maps(obs_k)
        m = len(maps)
        times = self.schedule.sample_ctm_triplet(n, config.ctm_jump, device=x0.device)
        t, _, s = times
        x_t = noised(x0_k, t)
        if config.contrastive.guidance_weight == 0:  # each sample under its own condition, against its data
            x_dsm, sigma_dsm, cond_dsm, target_dsm, quality_dsm = x_sigma, sigma, cond_k, x0_k, quality_k
        else:  # every map at every sample, against its teacher denoiser
            with torch.no_grad():
                target_dsm = torch.cat([teacher(x_sigma, sigma) for _, teacher in maps])
            x_dsm, sigma_dsm, cond_dsm = x_sigma.repeat(m, 1, 1), sigma.repeat(m), torch.cat([c for c, _ in maps])
            quality_dsm = None if quality_k is None else quality_k.repeat(m)
        # The same network on all inputs: one pass costs less than several on CPU (per-op overhead).
        out = self.generator(
            torch.cat([x_dsm, x_t.repeat(m, 1, 1)]), torch.cat([sigma_dsm, t.repeat(m)]),
            torch.cat([sigma_dsm, s.repeat(m)]), obs_k.repeat(x_dsm.shape[0] // n + m, 1),
            torch.cat([cond_dsm, *(c for c, _ in maps)]),
        )  # fmt: skip
        denoised, jumps = out[: x_dsm.shape[0]], out[x_dsm.shape[0] :].chunk(m)
        ctm = sum(
            ctm_loss(jump, x_t, self._ema_target(obs_k, condition), teacher, times, self.schedule, self.huber_c,
                     config.ctm_teacher_steps)
            for jump, (condition, teacher) in zip(jumps, maps, strict=True)
        ) / m  # fmt: skip
        dsm_term = self._dsm_term(denoised, target_dsm, sigma_dsm, quality_dsm).reshape(-1, n).mean(0)
        return {"dsm_loss": dsm_term.reshape(b, k).mean(1),
                "ctm_loss": (ctm * ambient_weight(config, t, quality_k)).reshape(b, k).mean(1)}  # fmt: skip

    def distilled_maps(self, obs: Tensor) -> list[tuple[Tensor, Denoiser]]:
        """The student's maps that are read, each as (its condition (N, 2), the teacher denoiser whose ODE it is
        distilled from), for observations obs (N, D): the "good" map inference samples with (unconditioned when the
        generator is), from the teacher's guided good ODE (`guided_denoiser`); and, when the student trains its own
        contrast against a self reference (its f is then read against that branch), the reference's map, from the
        teacher's unguided ODE under `reference_condition`."""
        config = self.config
        n = obs.shape[0]
        good = fixed_condition(config, 1.0, n, obs.device)
        maps = [(good, guided_denoiser(config, self.teacher, obs, config.contrastive.guidance_weight))]
        if config.generator_contrast_weight > 0 and scoring_choice(config).training.reference == "scored":
            reference = reference_condition(config, n, obs.device)
            maps.append((reference, lambda x, sigma: self.teacher(x, sigma, sigma, obs, reference)))
        return maps

    def _ema_target(self, obs: Tensor, condition: Tensor):
        """The CTM target network G_ema(x, t, s | condition) of observations obs (N, D)."""
        return lambda x, t, s: self.ema(x, t, s, obs, condition)

    def _dsm_term(self, denoised: Tensor, x0: Tensor, sigma: Tensor, quality: Tensor | None,
                  condition: Tensor | None = None) -> Tensor:  # fmt: skip
        """The DSM loss of g(x_sigma, sigma, sigma | condition) = `denoised`, (B k,), with the ambient baseline's
        mask."""
        weight = ambient_weight(self.config, sigma, quality, condition)
        return dsm_loss(denoised, x0, sigma, self.huber_c, self.schedule) * weight

    def trains_generator_contrast(self) -> bool:
        """True when this stage trains the generator's contrast and, with a "frozen" teacher-stage reference, its
        snapshot has been taken (after `reference_warmup_steps` updates)."""
        if self.config.generator_contrast_weight == 0:
            return False
        warmup = self.config.contrastive.reference_warmup_steps
        return not self.config.uses_frozen_reference or self.ema_updates.item() >= warmup

    def neighbours(self, batch: dict[str, Tensor]) -> Tensor | None:
        """The nearest bad chunks (B, K, H, A) the `nearest_bad_chunks` processor step adds (negatives=neighbours)."""
        if self.config.contrastive.negatives != "neighbours":
            return None
        if NEGATIVES_KEY not in batch:
            raise ValueError(
                f"`contrastive.negatives=neighbours` needs `{NEGATIVES_KEY}` in the batch, added by the preprocessor's "
                "`nearest_bad_chunks` step: train through lerobot-train on an annotated dataset."
            )
        return batch[NEGATIVES_KEY]

    def critic_loss(self, obs: Tensor, x0: Tensor, quality: Tensor | None) -> tuple[Tensor, Tensor]:
        """The critic's contrastive loss (B,) and accuracy (B,), with `critic_sampled_negatives` generator chunks."""
        sampled = None
        if (n := self.config.contrastive.critic_sampled_negatives) > 0:
            with torch.no_grad():
                sampled = self.sample_chunks(obs, n)
        return self.contrast.critic_loss(self.critic, obs, x0, quality, sampled)

    def generator_contrast_loss(
        self, obs: Tensor, x0: Tensor, quality: Tensor | None, neighbours: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The generator's contrastive loss (B,), accuracy (B,) and implicit reward (B, M) (see `Contrast`)."""
        scored, reference = self._heads(scoring_choice(self.config).training)
        return self.contrast.generator_loss(scored, reference, obs, x0, quality, neighbours)

    def _heads(self, reward: Reward) -> tuple[Head, Head]:
        """The scored network of `reward` and its reference, each with its head (policy/scoring_choice.py)."""
        scored = Head(getattr(self, reward.scored), reward.one_step)
        if reward.reference == "scored":
            return scored, scored
        return scored, Head(getattr(self, reward.reference), reward.reference_one_step)

    @torch.no_grad()
    def update(self) -> None:
        """EMA of the generator and, in the teacher stage, of the observation encoder (after each optimizer step).

        The decay warms up as min(ema_decay, (1 + n) / (10 + n)) over the n updates so far, so that a short
        CPU run is not dominated by the random initialisation.
        """
        n = self.ema_updates.item()
        decay = min(self.config.ema_decay, (1 + n) / (10 + n))
        pairs = [(self.ema, self.generator)]
        if self.config.stage == "teacher":
            pairs.append((self.ema_observation_encoder, self.observation_encoder))
        for ema, online in pairs:
            for averaged, current in zip(ema.parameters(), online.parameters(), strict=True):
                averaged.lerp_(current, 1 - decay)
            for averaged, current in zip(ema.buffers(), online.buffers(), strict=True):
                averaged.copy_(current)  # BatchNorm statistics (use_group_norm=false) are copied, not averaged
        self.ema_updates += 1
        if self.config.uses_frozen_reference and n + 1 == self.config.contrastive.reference_warmup_steps:
            self.reference.load_state_dict(self.generator.state_dict())

    # -------------------------------------------------------------------------------------------- inference
    def sample_chunks(self, obs: Tensor, n: int, quality: float = 1.0) -> Tensor:
        """n chunks per observation in ONE batched generator call per step: obs (B, D) -> (B, n, H, A).

        The generator is conditioned on `quality` (1 = the "expert", good demonstrations) when it is
        quality-conditioned, and unconditioned otherwise; a teacher's Heun sampler is guided away from the "bad"
        condition with `contrastive.guidance_weight` (`guided_denoiser`).
        """
        config = self.config
        b = obs.shape[0]
        obs_n = obs.repeat_interleave(n, dim=0)
        cond = fixed_condition(config, quality, b * n, obs.device)

        def level(sigma: Tensor) -> Tensor:
            return sigma.expand(b * n)

        x = torch.randn(b * n, config.horizon, self.action_dim, device=obs.device) * config.sigma_max
        if config.stage == "distill":
            sigmas = self.schedule.inference_sigmas(config.inference_steps).to(obs.device)
            s_min = level(sigmas[-1])
            for i, t in enumerate(sigmas[:-1]):
                if i > 0:  # chaining: re-noise the previous estimate (at sigma_min) to this level
                    x = x + (t**2 - sigmas[-1] ** 2).sqrt() * torch.randn_like(x)
                x = ctm_transition(x, self.ema(x, level(t), s_min, obs_n, cond), level(t), s_min)
        else:
            denoiser = guided_denoiser(config, self.ema, obs_n, config.contrastive.guidance_weight, quality)
            sigmas = self.schedule.inference_sigmas(config.teacher_inference_steps).to(obs.device)
            for t, u in zip(sigmas[:-1], sigmas[1:], strict=True):
                x = heun_step(denoiser, x, level(t), level(u))
        return x.reshape(b, n, config.horizon, self.action_dim)

    def contrast_scores(self, obs: Tensor, candidates: Tensor) -> Tensor:
        """Decoding score of each candidate, (B, N), higher is better (the critic's f, the decoding reward of
        policy/scoring_choice.py, or both)."""
        scored, reference = self._heads(scoring_choice(self.config).decoding)
        return self.contrast.decoding_scores(self.critic, scored, reference, obs, candidates)

    @torch.no_grad()
    def generate_chunk(self, batch: dict[str, Tensor]) -> Tensor:
        """Full (B, horizon, A) normalised chunk: N candidates, consensus filter, contrastive pick.

        Chunks are clipped to [-1, 1], the range of min-max normalised actions (as Diffusion Policy's
        `clip_sample`).
        """
        obs = self.observation(batch, inference=True)
        n = self.config.decoding.num_candidates
        candidates = self.sample_chunks(obs, n).clamp(-1, 1)
        if n == 1:
            self.last_decoding = {}
            return candidates[:, 0]
        chunk, self.last_decoding = decoding.contrastive_pick(
            candidates, self.contrast_scores(obs, candidates), self.config.decoding.alpha
        )
        return chunk
