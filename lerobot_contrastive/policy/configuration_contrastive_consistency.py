"""Configuration of the ``contrastive_consistency`` policy.

A Consistency Policy (Prasad et al., RSS 2024) on LeRobot: an EDM denoiser (the *teacher* stage) is
distilled by consistency trajectory matching (CTM) into a student that maps noise to an action chunk
in one network pass (the *distill* stage). On top of it, the contrastive objective of
"Consensus Sampling in Contrastive Decoding for Imitation Learning" (paper sections 3.3-3.5): a critic
f(s, a) trained to prefer good over bad demonstrations, a generator conditioned on demonstration
quality, and contrastive decoding over N candidate chunks at inference.
"""

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.types import FeatureType
from lerobot.optim import AdamWConfig, DiffuserSchedulerConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

STAGES = ("teacher", "distill")
CTM_JUMPS = ("neighbour", "uniform")
CONTRASTIVE_MODES = ("off", "infonce", "binary", "continuous")
DECODING_SCORES = ("critic", "expert_amateur", "both")
DEFAULT_NUM_CANDIDATES = 4


@dataclass
class ContrastiveConfig:
    """How demonstration quality (the `quality.*` columns of `lerobot-contrastive-annotate`) shapes training.

    mode:
        off         vanilla behaviour cloning on all demonstrations; labels are ignored, no critic loss.
        infonce     label-free critic: InfoNCE over the batch's chunks (paper eq. 3.5, first form).
        binary      critic with the binary form (good: log-softmax of +f, bad: log-softmax of -f);
                    the generator is conditioned on `quality.label`.
        continuous  the same two terms weighted by `score_feature` and 1 - score; the generator is
                    conditioned on that score.
    """

    mode: str = "off"
    # Per-frame feature giving the continuous quality in [0, 1] (`quality.score` is the paper's score_norm;
    # `quality.strength` is the trajectory-consensus strength).
    score_feature: str = "quality.score"
    # Weight of the critic's contrastive loss in the total loss.
    critic_weight: float = 1.0
    # Hidden widths of the critic MLP f(s, a).
    critic_hidden_dims: tuple[int, ...] = (256, 256)
    # Condition the generator on quality (an "expert" and an "amateur" in one network, as in
    # classifier-free guidance). Ignored when mode is off/infonce.
    label_conditioning: bool = True
    # Probability of dropping the quality condition during training (the unconditional branch).
    label_dropout: float = 0.2
    # Weight each sample's denoising / distillation loss by its quality, floored at `min_sample_weight`.
    quality_weighted_loss: bool = False
    min_sample_weight: float = 0.1
    # Extra negatives for the critic: this many chunks per observation drawn from the generator (0 = only
    # the other chunks of the batch). Costs one no-grad generator pass per training step.
    generator_negatives: int = 0

    def __post_init__(self):
        # draccus reads command-line values as YAML, where a bare `off` is the boolean false.
        if self.mode in (False, "False"):
            self.mode = "off"


@dataclass
class DecodingConfig:
    """Contrastive decoding at inference (paper sections 2 and 3.3).

    N candidate chunks come from ONE batched generator pass; candidates whose consensus density (a Gaussian
    kernel over pairwise distances, bandwidth = median pairwise distance) is below `alpha` times the best
    density are discarded (the plausibility constraint of contrastive decoding for text), and the kept
    candidate with the highest contrast score is executed.
    """

    # N; 1 means plain sampling. None: 4 with a contrastive mode (the largest N within 2x the batch-1 CPU latency
    # of N = 1 at 1 and 2 threads in benchmarks/latency.py, and no worse than 8 or 16 in
    # benchmarks/decoding_curve.py), 1 with mode=off (no critic to decode with).
    num_candidates: int | None = None
    # Plausibility threshold in (0, 1]: keep candidates with density >= alpha * max density.
    alpha: float = 0.1
    # critic: f(s, a); expert_amateur: denoising error under the "bad" condition minus under the "good"
    # condition (needs label conditioning); both: the sum of the two, each standardised over the candidates.
    score: str = "critic"
    # Noise level at which expert and amateur reconstruct a candidate (expert_amateur score).
    expert_amateur_sigma: float = 0.5


@PreTrainedConfig.register_subclass("contrastive_consistency")
@dataclass
class ContrastiveConsistencyConfig(PreTrainedConfig):
    """Consistency Policy with a contrastive objective and contrastive decoding.

    Inputs, `n_obs_steps` frames each, any of: `observation.state` (agent x, y), `observation.environment_state`
    (block keypoints), cameras (`observation.image`, `observation.images.*`, through LeRobot's
    DiffusionRgbEncoder, see policy/observation_encoder.py). Output: `horizon` actions of which
    `n_action_steps` are executed.
    Defaults are sized for 2 CPU cores; `configs/*gpu*.json` holds paper-scale sizes.
    """

    # Inputs / output structure (Diffusion Policy's Push-T defaults).
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    # Frames at the end of each episode that cannot start a full chunk (horizon - n_action_steps - n_obs + 1).
    drop_n_last_frames: int = 7

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MIN_MAX,
            "ENV": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    # Training stage: "teacher" trains the EDM denoiser; "distill" trains the one-step student from the
    # teacher checkpoint at `teacher_path` (a `pretrained_model` folder of a teacher run).
    stage: str = "teacher"
    teacher_path: str | None = None

    # 1-D temporal conditional U-Net (LeRobot's DiffusionConditionalUnet1d).
    down_dims: tuple[int, ...] = (64, 128, 256)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 64
    use_film_scale_modulation: bool = True
    gradient_checkpointing: bool = False

    # Vision (cameras only), LeRobot DiffusionConfig's fields and meaning: torchvision backbone, crop (random in
    # training when crop_is_random, centre in eval), GroupNorm instead of BatchNorm, spatial-softmax keypoints
    # (feature size 2 x keypoints per camera). Pretrained weights (e.g. "ResNet18_Weights.IMAGENET1K_V1") are
    # downloaded by torchvision, so they are off by default (offline machines).
    vision_backbone: str = "resnet18"
    crop_shape: tuple[int, int] | None = (84, 84)
    crop_is_random: bool = True
    pretrained_backbone_weights: str | None = None
    use_group_norm: bool = True
    spatial_softmax_num_keypoints: int = 32
    use_separate_rgb_encoder_per_camera: bool = False

    # Karras / EDM noise schedule (sigma_min 0.02 as in the Consistency Policy code; EDM uses 0.002).
    sigma_min: float = 0.02
    sigma_max: float = 80.0
    sigma_data: float = 0.5
    rho: float = 7.0
    num_bins: int = 80
    # Log-normal training sigmas of the denoising (DSM) loss.
    p_mean: float = -1.2
    p_std: float = 1.2
    # Pseudo-Huber constant; None = 0.00054 * sqrt(horizon * action_dim) (improved consistency training).
    huber_c: float | None = None
    # Noise levels drawn per loaded sample (the batch is repeated this many times): more learning per
    # sample when data loading, not compute, is the bottleneck (2-core CPU).
    noise_samples_per_item: int = 4

    # Distillation (CTM loss + DSM loss) and the EMA target network.
    ctm_weight: float = 1.0
    dsm_weight: float = 1.0
    # CTM intermediate time u between the student's t and s: "uniform" = anywhere on the grid in [s, t) (the CTM
    # paper), so the target is mostly the teacher's own ODE solution; "neighbour" = the grid bin after t (one
    # teacher step, as Consistency Policy), which bootstraps from the EMA network and learns far slower on a short
    # budget (benchmarks/results/distillation.md).
    ctm_jump: str = "uniform"
    # Heun steps of the teacher ODE solve t -> u in the CTM target (2 teacher passes each, no gradients).
    ctm_teacher_steps: int = 2
    ema_decay: float = 0.999

    # Inference: student steps (1 = one network pass sigma_max -> sigma_min; more = chaining).
    inference_steps: int = 1
    # Heun steps when sampling with a teacher-stage checkpoint (2 * steps network passes).
    teacher_inference_steps: int = 10

    contrastive: ContrastiveConfig = field(default_factory=ContrastiveConfig)
    decoding: DecodingConfig = field(default_factory=DecodingConfig)

    # Optimizer (AdamW: weight decay is the paper's L2 regularisation) and LR schedule.
    optimizer_lr: float = 1e-3
    optimizer_betas: tuple[float, float] = (0.95, 0.999)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0
    scheduler_name: str = "cosine"
    scheduler_warmup_steps: int = 200

    def __post_init__(self):
        super().__post_init__()
        if self.stage not in STAGES:
            raise ValueError(f"`stage` must be one of {STAGES}, got {self.stage!r}.")
        if self.contrastive.mode not in CONTRASTIVE_MODES:
            raise ValueError(f"`contrastive.mode` must be one of {CONTRASTIVE_MODES}, got {self.contrastive.mode!r}.")
        if self.decoding.score not in DECODING_SCORES:
            raise ValueError(f"`decoding.score` must be one of {DECODING_SCORES}, got {self.decoding.score!r}.")
        if self.decoding.num_candidates is None:
            self.decoding.num_candidates = DEFAULT_NUM_CANDIDATES if self.uses_critic else 1
        if self.decoding.num_candidates < 1:
            raise ValueError(f"`decoding.num_candidates` must be >= 1, got {self.decoding.num_candidates}.")
        if not 0 < self.decoding.alpha <= 1:
            raise ValueError(f"`decoding.alpha` must be in (0, 1], got {self.decoding.alpha}.")
        if self.decoding.num_candidates > 1 and not self.uses_critic:
            raise ValueError(
                "Contrastive decoding (`decoding.num_candidates` > 1) needs the critic of a contrastive mode: "
                "set `contrastive.mode=binary|continuous|infonce` or `decoding.num_candidates=1`."
            )
        if self.decoding.score != "critic" and not self.uses_quality_condition:
            raise ValueError(
                f"`decoding.score={self.decoding.score}` needs a quality-conditioned generator: use "
                "`contrastive.mode=binary|continuous` with `contrastive.label_conditioning=true`."
            )
        if not 0 <= self.contrastive.label_dropout < 1:
            raise ValueError(f"`contrastive.label_dropout` must be in [0, 1), got {self.contrastive.label_dropout}.")
        if self.inference_steps < 1 or self.teacher_inference_steps < 1:
            raise ValueError("`inference_steps` and `teacher_inference_steps` must be >= 1.")
        if self.ctm_jump not in CTM_JUMPS:
            raise ValueError(f"`ctm_jump` must be one of {CTM_JUMPS}, got {self.ctm_jump!r}.")
        if self.ctm_teacher_steps < 1:
            raise ValueError(f"`ctm_teacher_steps` must be >= 1, got {self.ctm_teacher_steps}.")
        if self.noise_samples_per_item < 1:
            raise ValueError(f"`noise_samples_per_item` must be >= 1, got {self.noise_samples_per_item}.")
        if not 0 < self.sigma_min < self.sigma_max:
            raise ValueError(f"Need 0 < sigma_min < sigma_max, got {self.sigma_min}, {self.sigma_max}.")
        if self.n_action_steps > self.horizon - self.n_obs_steps + 1:
            raise ValueError("`n_action_steps` must be <= horizon - n_obs_steps + 1.")
        if self.pretrained_backbone_weights and self.use_group_norm:
            raise ValueError(
                "`pretrained_backbone_weights` needs `use_group_norm=false` (GroupNorm would replace the pretrained "
                "BatchNorm layers), as in LeRobot's diffusion policy."
            )
        if self.horizon % (2 ** (len(self.down_dims) - 1)) != 0:
            raise ValueError(
                f"`horizon` ({self.horizon}) must be a multiple of the U-Net's downsampling factor "
                f"{2 ** (len(self.down_dims) - 1)} (len(down_dims) = {len(self.down_dims)})."
            )

    @property
    def uses_labels(self) -> bool:
        """True when training reads `quality.*` labels from an annotated dataset."""
        return self.contrastive.mode in ("binary", "continuous")

    @property
    def uses_quality_condition(self) -> bool:
        """True when the generator is conditioned on demonstration quality."""
        return self.uses_labels and self.contrastive.label_conditioning

    @property
    def uses_critic(self) -> bool:
        return self.contrastive.mode != "off"

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> DiffuserSchedulerConfig:
        return DiffuserSchedulerConfig(name=self.scheduler_name, num_warmup_steps=self.scheduler_warmup_steps)

    def validate_features(self) -> None:
        """Checks, before any training step, that the dataset/env provides what the policy reads."""
        inputs = self.input_features
        images = {key: ft for key, ft in inputs.items() if ft.type is FeatureType.VISUAL}
        observed = [key for key in (OBS_STATE, OBS_ENV_STATE) if key in inputs] + sorted(images)
        if not observed or ACTION not in self.output_features:
            raise ValueError(
                f"contrastive_consistency needs `{ACTION}` and at least one of `{OBS_STATE}`, `{OBS_ENV_STATE}` "
                f"or a camera (`observation.image`, `observation.images.*`); the dataset/env provides inputs "
                f"{sorted(inputs)}, outputs {sorted(self.output_features)}. "
                "Import Push-T demonstrations with `lerobot-contrastive-import`."
            )
        for key in [k for k in (OBS_STATE, OBS_ENV_STATE) if k in inputs] + [ACTION]:
            feature = inputs.get(key) or self.output_features.get(key)
            if len(feature.shape) != 1:
                raise ValueError(f"`{key}` must be a flat vector, got shape {tuple(feature.shape)}.")
        shapes = {tuple(ft.shape) for ft in images.values()}
        if len(shapes) > 1:
            raise ValueError(f"All cameras must have the same (C, H, W) shape, got {sorted(shapes)}.")
        for key, feature in images.items():
            if len(feature.shape) != 3:
                raise ValueError(f"Camera `{key}` must be (C, H, W), got shape {tuple(feature.shape)}.")
            if self.crop_shape is not None and any(c > d for c, d in zip(self.crop_shape, feature.shape[1:], strict=True)):
                raise ValueError(
                    f"`crop_shape={tuple(self.crop_shape)}` does not fit in camera `{key}` of (C, H, W) "
                    f"{tuple(feature.shape)}: use a crop no larger than the image, or `crop_shape=null`."
                )

    @property
    def observation_delta_indices(self) -> list:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list:
        return list(range(1 - self.n_obs_steps, 1 - self.n_obs_steps + self.horizon))

    @property
    def reward_delta_indices(self) -> None:
        return None
