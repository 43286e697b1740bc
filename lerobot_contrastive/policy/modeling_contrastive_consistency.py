"""ContrastiveConsistencyPolicy: Consistency Policy + contrastive objective + contrastive decoding, on LeRobot.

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
whose f then scores the decoding candidates). The generator is conditioned on demonstration quality when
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
from lerobot.utils.device_utils import resolve_safetensors_device
from safetensors.torch import load_file, load_model as load_model_as_safetensor
from torch import Tensor

from lerobot_contrastive.annotation import provenance
from lerobot_contrastive.policy import checkpointing, decoding
from lerobot_contrastive.policy.configuration_contrastive_consistency import SELF_REFERENCES
from lerobot_contrastive.policy.contrast import (
    Contrast,
    Head,
    ambient_weight,
    fixed_condition,
    guided_denoiser,
    reward_logs,
    training_condition,
)
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.karras import KarrasSchedule, ctm_transition, heun_step
from lerobot_contrastive.policy.negatives import NEGATIVES_KEY
from lerobot_contrastive.policy.losses import ctm_loss, dsm_loss, noised
from lerobot_contrastive.policy.networks import ConditionalDenoiser, Critic
from lerobot_contrastive.policy.observation_encoder import ObservationEncoder
from lerobot_contrastive.policy.processor_contrastive_consistency import dataset_bound_steps
from lerobot_contrastive.pusht_env import check_observation

# The frozen teacher of a distill run is read from `teacher_path` when the policy is built for training;
# when a distill checkpoint is loaded (eval, resume) its teacher weights come from the checkpoint itself,
# so `teacher_path` need not exist any more (e.g. on another machine). A pushed model (an inference export,
# see checkpointing.py) holds no teacher: evaluating it needs none, training it further reads `teacher_path`.
_LOADING_CHECKPOINT = contextvars.ContextVar("loading_checkpoint", default=False)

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
        self.contrast = Contrast(config, self.schedule)
        self.ema = self._frozen_copy(self.generator)
        # The "frozen" reference of a teacher: a snapshot of the generator after `reference_warmup_steps` (see update).
        self.reference = self._frozen_copy(self.generator) if config.uses_frozen_reference else None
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
        """LeRobot's loading; with a training dataset (`make_policy`'s `dataset_meta`), the preprocessor loaded
        next rebuilds its dataset-bound tables (quality labels, negatives) from that dataset when they came from
        another (annotation/provenance.py)."""
        token = _LOADING_CHECKPOINT.set(True)
        try:
            policy = super().from_pretrained(*args, **kwargs)
        finally:
            _LOADING_CHECKPOINT.reset(token)
        if kwargs.get("dataset_meta") is not None:
            provenance.announce_training_dataset(dataset_bound_steps(policy.config))
        return policy

    @staticmethod
    def _frozen_copy(module: torch.nn.Module) -> torch.nn.Module:
        frozen = copy.deepcopy(module)
        frozen.requires_grad_(False)
        return frozen

    def _load_teacher(self, teacher_path: str | None) -> None:
        """Loads the frozen teacher and warm-starts the student, EMA target and critic from it."""
        weights = self._read_teacher(teacher_path)
        for module in (self.teacher, self.generator, self.ema):
            module.load_state_dict(weights["ema"])
        # The student sees through the teacher's (EMA) observation encoder, frozen, so its targets stay exact.
        self.observation_encoder.load_state_dict(weights["ema_observation_encoder"])
        # The EMA continues from the teacher's: its decay warm-up must not restart at 0.1 on trained weights.
        self.ema_updates.copy_(weights["ema_updates"])
        if self.critic is not None and weights["critic"]:
            self.critic.load_state_dict(weights["critic"])
        logging.info("Loaded teacher from %s", teacher_path)

    def _read_teacher(self, teacher_path: str | None) -> dict:
        """The teacher at `teacher_path` (a local folder or Hub repo id), checked against this policy: its EMA
        generator, EMA observation encoder and critic state dicts (keys "ema", "ema_observation_encoder", "critic")
        and its EMA update count ("ema_updates")."""
        if not teacher_path:
            raise ValueError(
                "`stage=distill` needs a trained teacher: pass `--policy.teacher_path=<teacher run>/checkpoints/"
                "last/pretrained_model` (made with `--policy.stage=teacher`) or the Hub repo id it was pushed to."
            )
        try:
            folder = checkpointing.model_dir(teacher_path)
            teacher_cfg = PreTrainedConfig.from_pretrained(folder)
            state = load_file(folder / "model.safetensors")
        except Exception as err:  # noqa: BLE001 - any failure here means "no loadable teacher"
            raise ValueError(f"No loadable teacher at `teacher_path={teacher_path}`: {err}") from err
        if not isinstance(teacher_cfg, ContrastiveConsistencyConfig) or teacher_cfg.stage != "teacher":
            raise ValueError(
                f"`teacher_path={teacher_path}` is not a contrastive_consistency teacher-stage checkpoint."
            )
        mismatches = [
            f"{name}: teacher {getattr(teacher_cfg, name)} vs student {getattr(self.config, name)}"
            for name in _ARCHITECTURE_FIELDS
            if _comparable(getattr(teacher_cfg, name)) != _comparable(getattr(self.config, name))
        ]
        mismatches += _condition_mismatches(teacher_cfg, self.config)
        ours = {**self.config.input_features, **self.config.output_features}
        theirs = {**teacher_cfg.input_features, **teacher_cfg.output_features}
        for key in sorted(ours.keys() | theirs.keys()):
            mine, other = (None if f.get(key) is None else tuple(f[key].shape) for f in (ours, theirs))
            if mine != other:
                mismatches.append(f"feature {key}: teacher {other} vs student {mine}")
        if mismatches:
            raise ValueError(f"Teacher at {teacher_path} does not match this policy: " + "; ".join(mismatches))
        weights = {
            name: {k.removeprefix(f"{name}."): v for k, v in state.items() if k.startswith(f"{name}.")}
            for name in ("ema", "ema_observation_encoder", "critic")
        }
        return weights | {"ema_updates": state["ema_updates"]}

    # ------------------------------------------------------------------------- saving and loading
    def _save_pretrained(self, save_directory: Path, state_dict: dict[str, Tensor] | None = None) -> None:
        """A full checkpoint (for `--resume`), or within `checkpointing.inference_export()` what inference reads."""
        if checkpointing.exporting():
            state = self.state_dict() if state_dict is None else state_dict
            state_dict = checkpointing.inference_state(state, self.training_only_prefixes())
        super()._save_pretrained(save_directory, state_dict=state_dict)

    def push_model_to_hub(self, *args, **kwargs):
        """LeRobot's push (lerobot-train's `--policy.push_to_hub=true`) of an inference export."""
        with checkpointing.inference_export():
            return super().push_model_to_hub(*args, **kwargs)

    def push_to_hub(self, *args, **kwargs):
        """`HubMixin.push_to_hub` of an inference export."""
        with checkpointing.inference_export():
            return super().push_to_hub(*args, **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """Loads a checkpoint, or an inference export: its EMA also seeds the online generator, and a distill
        export's teacher is read from `teacher_path` if the policy is trained further (see `train`)."""
        if not checkpointing.is_inference_export(model_file):
            return super()._load_as_safetensor(model, model_file, map_location, strict)
        missing, unexpected = load_model_as_safetensor(
            model, model_file, strict=False, device=resolve_safetensors_device(map_location)
        )
        checkpointing.check_export_keys(missing, unexpected, model.training_only_prefixes(), model_file)
        model.generator.load_state_dict(model.ema.state_dict())
        if model.config.stage == "teacher":
            model.observation_encoder.load_state_dict(model.ema_observation_encoder.state_dict())
        model._teacher_pending = model.config.stage == "distill" and not model._decodes_with_teacher()
        return model

    def training_only_prefixes(self) -> tuple[str, ...]:
        """State-dict prefixes that inference never reads: the online generator (sampling uses the EMA), the online
        observation encoder of a teacher (its EMA encodes), and the frozen teacher unless decoding reads it."""
        prefixes = ["generator."]
        if self.config.stage == "teacher":
            prefixes.append("observation_encoder.")
        if not self._decodes_with_teacher():
            prefixes.append("teacher.")
        return tuple(prefixes)

    def _decodes_with_teacher(self) -> bool:
        """True when contrastive decoding reads the frozen teacher: a student's `frozen` reference, or a student
        whose candidates the teacher's f scores (`config.scores_with_teacher`)."""
        return (
            self.config.stage == "distill"
            and (self.config.contrastive.reference == "frozen" or self.config.scores_with_teacher)
            and self.config.decoding.score in ("generator", "both")
        )

    def train(self, mode: bool = True):
        """nn.Module.train; training a distill policy loaded from an inference export first reads its teacher."""
        if mode and getattr(self, "_teacher_pending", False):
            self.teacher.load_state_dict(self._read_teacher(self.config.teacher_path)["ema"])
            self._teacher_pending = False
            logging.info("Loaded the frozen teacher of this inference export from %s", self.config.teacher_path)
        return super().train(mode)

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
        key = self.config.quality_feature
        if key not in batch:
            raise ValueError(
                f"`contrastive.mode={self.config.contrastive.mode}` needs `{key}` in the batch: {ANNOTATE_HINT}."
            )
        return batch[key].reshape(-1).float()

    # -------------------------------------------------------------------------------------- training
    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        """Total loss (scalar, or (B,) with reduction="none") and each term for lerobot-train's log."""
        obs = self._observation(batch)
        x0 = batch[ACTION]
        quality = self._quality(batch) if self.config.uses_labels else None
        terms = self._imitation_terms(obs, x0, quality)
        per_sample = self.config.dsm_weight * terms["dsm_loss"]
        if "ctm_loss" in terms:
            per_sample = per_sample + self.config.ctm_weight * terms["ctm_loss"]
        if quality is not None and self.config.contrastive.quality_weighted_loss:
            per_sample = per_sample * quality.clamp_min(self.config.contrastive.min_sample_weight)

        logs = {}
        if self._trains_generator_contrast():
            terms["generator_contrast_loss"], terms["generator_contrast_accuracy"], reward = (
                self._generator_contrast_loss(obs, x0, quality, self._neighbours(batch))
            )
            per_sample = per_sample + self.config.generator_contrast_weight * terms["generator_contrast_loss"]
            logs = reward_logs(reward, terms["generator_contrast_accuracy"], quality)
        if self.critic is not None:
            terms["critic_loss"], terms["critic_accuracy"] = self._critic_loss(obs, x0, quality)
            per_sample = per_sample + self.config.contrastive.critic_weight * terms["critic_loss"]

        logs |= {name: value.mean().item() for name, value in terms.items()}
        if reduction == "none":
            return per_sample, logs
        return per_sample.mean(), logs

    def _imitation_terms(self, obs: Tensor, x0: Tensor, quality: Tensor | None) -> dict[str, Tensor]:
        """The DSM loss and, in distillation, the CTM loss, (B,) each, averaged over `noise_samples_per_item` noise
        levels per loaded sample (the batch is repeated); the ambient baseline drops a bad sample's levels outside
        its range. With `guidance_weight` > 0 the CTM target solves the guided teacher ODE and the student and its
        EMA target are conditioned on "good". In distillation the DSM pass and the student's CTM jump are one
        generator pass over both inputs (batch 2 B k)."""
        config = self.config
        b, k = x0.shape[0], config.noise_samples_per_item
        cond = training_condition(config, quality, b, x0.device, self.training)
        obs_k, x0_k, cond_k = (v.repeat_interleave(k, dim=0) for v in (obs, x0, cond))
        quality_k = None if quality is None else quality.repeat_interleave(k)

        sigma = self.schedule.sample_training_sigmas(b * k, config.p_mean, config.p_std, x0.device)
        x_sigma = noised(x0_k, sigma)
        if config.stage != "distill":
            denoised = self.generator(x_sigma, sigma, sigma, obs_k, cond_k)
            return {"dsm_loss": self._dsm_term(denoised, x0_k, sigma, quality_k).reshape(b, k).mean(1)}
        guidance = config.contrastive.guidance_weight
        cond_ctm = cond_k if guidance == 0 else fixed_condition(config, 1.0, b * k, x0.device)
        times = self.schedule.sample_ctm_triplet(b * k, config.ctm_jump, device=x0.device)
        t, _, s = times
        x_t = noised(x0_k, t)
        # The same network on two inputs: one pass of batch 2 B k costs less than two of B k on CPU (per-op overhead).
        denoised, jump = self.generator(
            torch.cat([x_sigma, x_t]), torch.cat([sigma, t]), torch.cat([sigma, s]), obs_k.repeat(2, 1),
            torch.cat([cond_k, cond_ctm]),
        ).chunk(2)  # fmt: skip

        def target(x, t, s):
            return self.ema(x, t, s, obs_k, cond_ctm)

        if guidance == 0:

            def teacher(x, sigma):
                return self.teacher(x, sigma, sigma, obs_k, cond_k)

        else:
            teacher = guided_denoiser(config, self.teacher, obs_k, guidance)
        ctm = ctm_loss(jump, x_t, target, teacher, times, self.schedule, self.huber_c, config.ctm_teacher_steps)
        return {"dsm_loss": self._dsm_term(denoised, x0_k, sigma, quality_k).reshape(b, k).mean(1),
                "ctm_loss": (ctm * ambient_weight(config, t, quality_k)).reshape(b, k).mean(1)}  # fmt: skip

    def _dsm_term(self, denoised: Tensor, x0: Tensor, sigma: Tensor, quality: Tensor | None) -> Tensor:
        """The DSM loss of g(x_sigma, sigma, sigma) = `denoised`, (B k,), with the ambient baseline's mask."""
        return dsm_loss(denoised, x0, sigma, self.huber_c, self.schedule) * ambient_weight(self.config, sigma, quality)

    def _trains_generator_contrast(self) -> bool:
        """True when this stage trains the generator's contrast and, with a "frozen" teacher-stage reference, its
        snapshot has been taken (after `reference_warmup_steps` updates)."""
        if self.config.generator_contrast_weight == 0:
            return False
        warmup = self.config.contrastive.reference_warmup_steps
        return not self.config.uses_frozen_reference or self.ema_updates.item() >= warmup

    def _neighbours(self, batch: dict[str, Tensor]) -> Tensor | None:
        """The nearest bad chunks (B, K, H, A) the `nearest_bad_chunks` processor step adds (negatives=neighbours)."""
        if self.config.contrastive.negatives != "neighbours":
            return None
        if NEGATIVES_KEY not in batch:
            raise ValueError(
                f"`contrastive.negatives=neighbours` needs `{NEGATIVES_KEY}` in the batch, added by the preprocessor's "
                "`nearest_bad_chunks` step: train through lerobot-train on an annotated dataset."
            )
        return batch[NEGATIVES_KEY]

    def _critic_loss(self, obs: Tensor, x0: Tensor, quality: Tensor | None) -> tuple[Tensor, Tensor]:
        """The critic's contrastive loss (B,) and accuracy (B,), with `critic_sampled_negatives` generator chunks."""
        sampled = None
        if (n := self.config.contrastive.critic_sampled_negatives) > 0:
            with torch.no_grad():
                sampled = self._sample_chunks(obs, n)
        return self.contrast.critic_loss(self.critic, obs, x0, quality, sampled)

    def _generator_contrast_loss(
        self, obs: Tensor, x0: Tensor, quality: Tensor | None, neighbours: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The generator's contrastive loss (B,), accuracy (B,) and implicit reward (B, M) (see `Contrast`)."""
        scored = Head(self.generator, one_step=self.config.stage == "distill")
        return self.contrast.generator_loss(scored, self._reference_head(scored), obs, x0, quality, neighbours)

    def _reference_head(self, scored: Head) -> Head:
        """What `scored`'s implicit reward is measured against: itself under another condition (amateur,
        unconditional), the EMA, or the frozen snapshot / the teacher with its denoiser head."""
        reference = self.config.contrastive.reference
        if reference in SELF_REFERENCES:
            return scored
        if reference == "ema":
            return Head(self.ema, scored.one_step)
        return Head(self.reference if self.config.stage == "teacher" else self.teacher)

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
        if self.config.uses_frozen_reference and n + 1 == self.config.contrastive.reference_warmup_steps:
            self.reference.load_state_dict(self.generator.state_dict())

    # ------------------------------------------------------------------------------------- inference
    def _sample_chunks(self, obs: Tensor, n: int, quality: float = 1.0) -> Tensor:
        """n chunks per observation in ONE batched generator call per step: obs (B, D) -> (B, n, H, A).

        The generator is conditioned on `quality` (1 = the "expert", good demonstrations) when it is
        quality-conditioned, and unconditioned otherwise; a teacher's Heun sampler is guided away from the "bad"
        condition with `contrastive.guidance_weight` (`guided_denoiser`).
        """
        b = obs.shape[0]
        obs_n = obs.repeat_interleave(n, dim=0)
        cond = fixed_condition(self.config, quality, b * n, obs.device)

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
            denoiser = guided_denoiser(self.config, self.ema, obs_n, self.config.contrastive.guidance_weight, quality)
            sigmas = self.schedule.inference_sigmas(self.config.teacher_inference_steps).to(obs.device)
            for t, u in zip(sigmas[:-1], sigmas[1:], strict=True):
                x = heun_step(denoiser, x, level(t), level(u))
        return x.reshape(b, n, self.config.horizon, self.action_dim)

    def _contrast_scores(self, obs: Tensor, candidates: Tensor) -> Tensor:
        """Decoding score of each candidate, (B, N), higher is better."""
        # A student that did not train the contrast is scored by its teacher's f (the teacher's denoiser head).
        scored = (
            Head(self.teacher) if self.config.scores_with_teacher else Head(self.ema, self.config.stage == "distill")
        )
        return self.contrast.decoding_scores(self.critic, scored, self._reference_head(scored), obs, candidates)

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
        check_observation(list(self.config.input_features), batch)
        batch = {k: v for k, v in batch.items() if k != ACTION}
        self._queues = populate_queues(self._queues, batch)
        if len(self._queues[ACTION]) == 0:
            self._queues[ACTION].extend(self.predict_action_chunk(batch).transpose(0, 1))
        return self._queues[ACTION].popleft()


def _comparable(value):
    """Config values as compared between teacher and student: a list and a tuple of the same items are equal."""
    return tuple(value) if isinstance(value, list | tuple) else value


def _condition_mismatches(teacher: ContrastiveConsistencyConfig, student: ContrastiveConsistencyConfig) -> list[str]:
    """Reasons the teacher's quality conditioning cannot feed the student's (empty when compatible)."""
    if teacher.uses_quality_condition != student.uses_quality_condition:
        return [
            f"quality conditioning: teacher {'on' if teacher.uses_quality_condition else 'off'} "
            f"(contrastive.mode={teacher.contrastive.mode}) vs student "
            f"{'on' if student.uses_quality_condition else 'off'} (contrastive.mode={student.contrastive.mode}); "
            "distil with the teacher's contrastive.mode and contrastive.label_conditioning"
        ]
    if not student.uses_quality_condition:
        return []
    if teacher.quality_feature != student.quality_feature:
        return [
            f"quality condition: teacher conditioned on {teacher.quality_feature} vs student on "
            f"{student.quality_feature}"
        ]
    return []
