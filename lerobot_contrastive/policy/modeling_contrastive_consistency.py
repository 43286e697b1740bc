"""ContrastiveConsistencyPolicy: Consistency Policy + contrastive critic + contrastive decoding, on LeRobot.

Stages (both through stock `lerobot-train`):
  teacher  an EDM denoiser g(x, t, t) trained with the DSM loss (several noise levels per loaded sample);
  distill  a student g(x, t, s) warm-started from the teacher's EMA weights, trained with CTM + DSM against
           the frozen teacher and its own EMA (the CTM target); it maps sigma_max noise to a chunk in one pass.
Both stages keep an exponential moving average (`ema`) of the generator; inference uses it, as Diffusion
Policy and Consistency Policy do.
In every stage the critic f(s, a) is trained with the contrastive loss of `contrastive.mode`, and the
generator is conditioned on demonstration quality when `contrastive.label_conditioning` is on.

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
"""

import contextvars
import copy
import logging
from collections import deque
from pathlib import Path

import torch
from lerobot.configs import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.utils import populate_queues
from lerobot.utils.constants import ACTION
from safetensors.torch import load_file
from torch import Tensor

from lerobot_contrastive.policy import decoding
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.karras import KarrasSchedule, ctm_transition, heun_step
from lerobot_contrastive.policy.losses import ctm_loss, dsm_loss, infonce_loss, quality_contrastive_loss
from lerobot_contrastive.policy.networks import ConditionalDenoiser, Critic
from lerobot_contrastive.policy.observation_encoder import ObservationEncoder

# The frozen teacher of a distill run is read from `teacher_path` when the policy is built for training;
# when a distill checkpoint is loaded (eval, resume) its teacher weights come from the checkpoint itself,
# so `teacher_path` need not exist any more (e.g. on another machine).
_LOADING_CHECKPOINT = contextvars.ContextVar("loading_checkpoint", default=False)

QUALITY_LABEL = "quality.label"
ANNOTATE_HINT = "annotate the dataset first with `lerobot-contrastive-annotate`"
# Teacher config fields that must equal the student's for the weights to transfer.
_ARCHITECTURE_FIELDS = (
    "n_obs_steps", "horizon", "down_dims", "kernel_size", "n_groups", "diffusion_step_embed_dim",
    "use_film_scale_modulation", "sigma_min", "sigma_max", "sigma_data", "vision_backbone", "crop_shape",
    "use_group_norm", "spatial_softmax_num_keypoints", "use_separate_rgb_encoder_per_camera",
)  # fmt: skip


class ContrastiveConsistencyPolicy(PreTrainedPolicy):
    """One-step action chunks (Consistency Policy) that prefer good over bad demonstrations."""

    config_class = ContrastiveConsistencyConfig
    name = "contrastive_consistency"

    def __init__(self, config: ContrastiveConsistencyConfig, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.schedule = KarrasSchedule(
            config.sigma_min, config.sigma_max, config.sigma_data, config.rho, config.num_bins
        )
        self.action_dim = config.action_feature.shape[0]
        # Pretrained backbone weights only for a fresh teacher: a checkpoint or a teacher overwrites them.
        pretrained = config.stage == "teacher" and not _LOADING_CHECKPOINT.get()
        self.observation_encoder = ObservationEncoder(config, pretrained=pretrained)
        obs_dim = self.observation_encoder.output_dim
        self.huber_c = config.huber_c or 0.00054 * (config.horizon * self.action_dim) ** 0.5
        self.generator = ConditionalDenoiser(config, obs_dim, self.schedule)
        self.critic = (
            Critic(obs_dim, config.horizon * self.action_dim, config.contrastive.critic_hidden_dims)
            if config.uses_critic
            else None
        )
        self.ema = self._frozen_copy(self.generator)
        if config.stage == "teacher":
            self.ema_observation_encoder = self._frozen_copy(self.observation_encoder)
        else:
            self.observation_encoder.freeze()
        self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        if config.stage == "distill":
            self.teacher = self._frozen_copy(self.generator)
            if not _LOADING_CHECKPOINT.get():
                self._load_teacher(config.teacher_path)
        self.last_decoding: dict[str, Tensor] = {}
        self.reset()

    @classmethod
    def from_pretrained(cls, *args, **kwargs):
        token = _LOADING_CHECKPOINT.set(True)
        try:
            return super().from_pretrained(*args, **kwargs)
        finally:
            _LOADING_CHECKPOINT.reset(token)

    @staticmethod
    def _frozen_copy(module: torch.nn.Module) -> torch.nn.Module:
        frozen = copy.deepcopy(module)
        frozen.requires_grad_(False)
        return frozen

    def _load_teacher(self, teacher_path: str | None) -> None:
        """Loads the frozen teacher and warm-starts the student, EMA target and critic from it."""
        if not teacher_path:
            raise ValueError(
                "`stage=distill` needs a trained teacher: pass `--policy.teacher_path=<teacher run>/checkpoints/"
                "last/pretrained_model` (made with `--policy.stage=teacher`)."
            )
        weights = Path(teacher_path) / "model.safetensors"
        try:
            teacher_cfg = PreTrainedConfig.from_pretrained(teacher_path)
            state = load_file(weights)
        except Exception as err:  # noqa: BLE001 - any failure here means "no loadable teacher"
            raise ValueError(f"No loadable teacher at `teacher_path={teacher_path}`: {err}") from err
        if not isinstance(teacher_cfg, ContrastiveConsistencyConfig) or teacher_cfg.stage != "teacher":
            raise ValueError(
                f"`teacher_path={teacher_path}` is not a contrastive_consistency teacher-stage checkpoint."
            )
        mismatches = [
            f"{name}: teacher {getattr(teacher_cfg, name)} vs student {getattr(self.config, name)}"
            for name in _ARCHITECTURE_FIELDS
            if getattr(teacher_cfg, name) != getattr(self.config, name)
        ]
        ours = {**self.config.input_features, **self.config.output_features}
        theirs = {**teacher_cfg.input_features, **teacher_cfg.output_features}
        for key in sorted(ours.keys() | theirs.keys()):
            mine, other = (None if f.get(key) is None else tuple(f[key].shape) for f in (ours, theirs))
            if mine != other:
                mismatches.append(f"feature {key}: teacher {other} vs student {mine}")
        if mismatches:
            raise ValueError(f"Teacher at {teacher_path} does not match this policy: " + "; ".join(mismatches))
        generator_state = {k.removeprefix("ema."): v for k, v in state.items() if k.startswith("ema.")}
        for module in (self.teacher, self.generator, self.ema):
            module.load_state_dict(generator_state)
        prefix = "ema_observation_encoder."
        encoder_state = {k.removeprefix(prefix): v for k, v in state.items() if k.startswith(prefix)}
        self.observation_encoder.load_state_dict(encoder_state)
        critic_state = {k.removeprefix("critic."): v for k, v in state.items() if k.startswith("critic.")}
        if self.critic is not None and critic_state:
            self.critic.load_state_dict(critic_state)
        logging.info("Loaded teacher from %s", teacher_path)

    def get_optim_params(self) -> list[torch.nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self):
        """Clears the observation and action queues; call on env.reset()."""
        self._queues = {key: deque(maxlen=self.config.n_obs_steps) for key in self.observation_encoder.keys}
        self._queues[ACTION] = deque(maxlen=self.config.n_action_steps)

    # ----------------------------------------------------------------------------------------- inputs
    def _observation(self, batch: dict[str, Tensor], inference: bool = False) -> Tensor:
        """(B, n_obs, ...) observations -> flat (B, obs_dim) conditioning, computed once per batch.

        Training encodes with the online encoder; inference with a teacher-stage policy with its EMA.
        """
        encoder = self.observation_encoder
        if inference and self.config.stage == "teacher":
            encoder = self.ema_observation_encoder
        return encoder(batch)

    def _quality(self, batch: dict[str, Tensor]) -> Tensor:
        """Per-sample quality in [0, 1], (B,): the binary label or the continuous score."""
        key = QUALITY_LABEL if self.config.contrastive.mode == "binary" else self.config.contrastive.score_feature
        if key not in batch:
            raise ValueError(
                f"`contrastive.mode={self.config.contrastive.mode}` needs `{key}` in the batch: {ANNOTATE_HINT}."
            )
        return batch[key].reshape(-1).float()

    def _condition(self, quality: Tensor | None, batch_size: int, device) -> Tensor:
        """(q, present) pairs, (B, 2); present = 0 (dropped or unconditioned) is the unconditional branch."""
        if quality is None or not self.config.uses_quality_condition:
            return torch.zeros(batch_size, 2, device=device)
        present = torch.ones(batch_size, device=device)
        if self.training:
            present = (torch.rand(batch_size, device=device) >= self.config.contrastive.label_dropout).float()
        return torch.stack([quality * present, present], dim=-1)

    # -------------------------------------------------------------------------------------- training
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Total loss (scalar, or (B,) with reduction="none") and each term for lerobot-train's log."""
        obs = self._observation(batch)
        x0 = batch[ACTION]
        b, k = x0.shape[0], self.config.noise_samples_per_item
        quality = self._quality(batch) if self.config.uses_labels else None
        cond = self._condition(quality, b, x0.device)

        # Several noise levels per loaded sample: repeat the batch k times.
        obs_k, x0_k, cond_k = (v.repeat_interleave(k, dim=0) for v in (obs, x0, cond))

        def g(x, t, s):
            return self.generator(x, t, s, obs_k, cond_k)

        sigma = self.schedule.sample_training_sigmas(b * k, self.config.p_mean, self.config.p_std, x0.device)
        terms = {"dsm_loss": dsm_loss(g, x0_k, sigma, self.huber_c, self.schedule).reshape(b, k).mean(1)}
        generator_loss = self.config.dsm_weight * terms["dsm_loss"]
        if self.config.stage == "distill":

            def target(x, t, s):
                return self.ema(x, t, s, obs_k, cond_k)

            def teacher(x, sigma):
                return self.teacher(x, sigma, sigma, obs_k, cond_k)

            terms["ctm_loss"] = ctm_loss(
                g, target, teacher, x0_k, self.schedule, self.huber_c, self.config.ctm_jump,
                self.config.ctm_teacher_steps,
            ).reshape(b, k).mean(1)  # fmt: skip
            generator_loss = generator_loss + self.config.ctm_weight * terms["ctm_loss"]
        if quality is not None and self.config.contrastive.quality_weighted_loss:
            generator_loss = generator_loss * quality.clamp_min(self.config.contrastive.min_sample_weight)

        per_sample = generator_loss
        if self.critic is not None:
            terms["critic_loss"], terms["critic_accuracy"] = self._critic_loss(obs, x0, quality)
            per_sample = per_sample + self.config.contrastive.critic_weight * terms["critic_loss"]

        logs = {name: value.mean().item() for name, value in terms.items()}
        if reduction == "none":
            return per_sample, logs
        return per_sample.mean(), logs

    def _critic_loss(self, obs: Tensor, x0: Tensor, quality: Tensor | None) -> tuple[Tensor, Tensor]:
        """Contrastive critic loss per sample (B,) over candidates = the batch's chunks (+ generator samples).

        Also returns, per sample, whether f ranks the sample's own chunk first (1) or not (0).
        """
        b = x0.shape[0]
        candidates = x0.unsqueeze(0).expand(b, *x0.shape)  # (B, B, H, A): row i pairs s_i with every a_j
        if self.config.contrastive.generator_negatives > 0:
            with torch.no_grad():
                negatives = self._sample_chunks(obs, self.config.contrastive.generator_negatives)
            candidates = torch.cat([candidates, negatives], dim=1)
        logits = self.critic(obs, candidates)
        accuracy = (logits.argmax(dim=1) == torch.arange(b, device=x0.device)).float()
        if self.config.contrastive.mode == "infonce":
            return infonce_loss(logits), accuracy
        return quality_contrastive_loss(logits, quality), accuracy

    @torch.no_grad()
    def update(self) -> None:
        """EMA of the generator and, in the teacher stage, of the observation encoder (lerobot-train calls this
        after each optimizer step).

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

    # ------------------------------------------------------------------------------------- inference
    def _sample_chunks(self, obs: Tensor, n: int, quality: float = 1.0) -> Tensor:
        """n chunks per observation in ONE batched generator call per step: obs (B, D) -> (B, n, H, A).

        The generator is conditioned on `quality` (1 = the "expert", good demonstrations) when it is
        quality-conditioned, and unconditioned otherwise.
        """
        b = obs.shape[0]
        obs_n = obs.repeat_interleave(n, dim=0)
        q = torch.full((b * n,), quality, device=obs.device) if self.config.uses_quality_condition else None
        cond = self._condition(q, b * n, obs.device)

        def level(sigma: Tensor) -> Tensor:
            return sigma.expand(b * n)

        x = torch.randn(b * n, self.config.horizon, self.action_dim, device=obs.device) * self.config.sigma_max
        if self.config.stage == "distill":
            sigmas = self.schedule.inference_sigmas(self.config.inference_steps).to(obs.device)
            s_min = level(sigmas[-1])
            for i, t in enumerate(sigmas[:-1]):
                if i > 0:  # chaining: re-noise the previous estimate (at sigma_min) to this level
                    x = x + (t**2 - sigmas[-1] ** 2).sqrt() * torch.randn_like(x)
                x = ctm_transition(x, self.ema(x, level(t), s_min, obs_n, cond), level(t), s_min)
        else:

            def denoiser(x_: Tensor, sigma: Tensor) -> Tensor:
                return self.ema(x_, sigma, sigma, obs_n, cond)

            sigmas = self.schedule.inference_sigmas(self.config.teacher_inference_steps).to(obs.device)
            for t, u in zip(sigmas[:-1], sigmas[1:], strict=True):
                x = heun_step(denoiser, x, level(t), level(u))
        return x.reshape(b, n, self.config.horizon, self.action_dim)

    def _expert_amateur_score(self, obs: Tensor, candidates: Tensor) -> Tensor:
        """Amateur minus expert reconstruction error of each candidate at one noise level, (B, N).

        A proxy of log p_expert - log p_amateur: a chunk the good-conditioned denoiser reconstructs better
        than the bad-conditioned one is typical of good demonstrations and atypical of bad ones.
        """
        b, n = candidates.shape[:2]
        flat = candidates.flatten(0, 1)
        sigma = torch.full((b * n,), self.config.decoding.expert_amateur_sigma, device=obs.device)
        x = flat + sigma.reshape(-1, 1, 1) * torch.randn_like(flat)
        expert = self._condition(torch.ones(b * n, device=obs.device), b * n, obs.device)
        amateur = self._condition(torch.zeros(b * n, device=obs.device), b * n, obs.device)
        denoised = self.ema(
            x.repeat(2, 1, 1),
            sigma.repeat(2),
            sigma.repeat(2),
            obs.repeat_interleave(n, 0).repeat(2, 1),
            torch.cat([expert, amateur]),
        )
        error = (denoised - flat.repeat(2, 1, 1)).flatten(1).pow(2).sum(1).reshape(2, b, n)
        return error[1] - error[0]

    def _contrast_scores(self, obs: Tensor, candidates: Tensor) -> Tensor:
        """Decoding score of each candidate, (B, N), higher is better."""
        kind = self.config.decoding.score
        if kind == "critic":
            return self.critic(obs, candidates)
        if kind == "expert_amateur":
            return self._expert_amateur_score(obs, candidates)
        return decoding.standardise(self.critic(obs, candidates)) + decoding.standardise(
            self._expert_amateur_score(obs, candidates)
        )

    @torch.no_grad()
    def generate_chunk(self, batch: dict[str, Tensor]) -> Tensor:
        """Full (B, horizon, A) normalised chunk: N candidates, consensus filter, contrastive pick.

        Chunks are clipped to [-1, 1], the range of min-max normalised actions (as Diffusion Policy's
        `clip_sample`).
        """
        obs = self._observation(batch, inference=True)
        n = self.config.decoding.num_candidates
        candidates = self._sample_chunks(obs, n).clamp(-1, 1)
        if n == 1:
            self.last_decoding = {}
            return candidates[:, 0]
        chunk, self.last_decoding = decoding.contrastive_pick(
            candidates, self._contrast_scores(obs, candidates), self.config.decoding.alpha
        )
        return chunk

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The n_action_steps actions to execute, (B, n_action_steps, A), from (B, n_obs, ...) observations."""
        keys = self.observation_encoder.keys
        if len(self._queues[keys[0]]) > 0:
            batch = {key: torch.stack(list(self._queues[key]), dim=1) for key in keys}
        start = self.config.n_obs_steps - 1
        return self.generate_chunk(batch)[:, start : start + self.config.n_action_steps]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """One action (B, A) per call; a new chunk is generated every n_action_steps calls."""
        batch = {k: v for k, v in batch.items() if k != ACTION}
        self._queues = populate_queues(self._queues, batch)
        if len(self._queues[ACTION]) == 0:
            self._queues[ACTION].extend(self.predict_action_chunk(batch).transpose(0, 1))
        return self._queues[ACTION].popleft()
