"""Configuration of the ``contrastive_consistency`` policy.

A Consistency Policy (Prasad et al., RSS 2024) on LeRobot: an EDM denoiser (the *teacher* stage) is
distilled by consistency trajectory matching (CTM) into a student that maps noise to an action chunk
in one network pass (the *distill* stage). On top of it, the contrastive objective of
"Consensus Sampling in Contrastive Decoding for Imitation Learning" (paper sections 3.3-3.5): a contrast f(s, a)
trained to prefer good over bad demonstrations (by default the generator's own implicit reward; optionally a
separate MLP critic), a generator conditioned on demonstration quality, and contrastive decoding over N candidate
chunks at inference.

Every field is a `--policy.<name>` flag (nested ones `--policy.contrastive.<name>`, `--policy.decoding.<name>`).
A field whose default is None is derived from other flags, all in `_resolve_defaults`; why the defaults are what
they are (and what was measured) is in docs/contrastive_objective.md and docs/decoding.md ("Why these defaults").
"""

from dataclasses import dataclass, field

from diffusers.optimization import SchedulerType

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.types import FeatureType
from lerobot.optim import AdamWConfig, DiffuserSchedulerConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE

from lerobot_contrastive.annotation.noise import NOISE_KINDS
from lerobot_contrastive.flags import check, check_choice
from lerobot_contrastive.policy.karras import CTM_JUMPS
from lerobot_contrastive.policy.scoring_choice import scoring_choice

STAGES = ("teacher", "distill")
CONTRASTIVE_MODES = ("off", "infonce", "binary", "continuous")
CONTRASTS = ("generator", "critic", "both", "none")
REFERENCES = ("amateur", "unconditional", "frozen", "ema")
NEGATIVE_SOURCES = ("batch", "noised", "neighbours")
AMBIENT_SIGMAS = ("masked", "in_range")
DECODING_SCORES = ("generator", "critic", "both")
DEFAULT_NUM_CANDIDATES = 4
# The LR schedules `DiffuserSchedulerConfig` can build.
SCHEDULERS = tuple(s.value for s in SchedulerType)


@dataclass
class ContrastiveConfig:
    """How demonstration quality (the `quality.*` columns of `lerobot-contrastive-annotate`) shapes training.

    mode:
        off         vanilla behaviour cloning on all demonstrations; labels are ignored, no contrastive loss.
        infonce     label-free: InfoNCE of the own chunk against its negatives (paper eq. 3.5, first form).
        binary      good chunks pulled up, bad chunks pushed down (log-softmax of +f / -f over the candidates);
                    the generator is conditioned on `quality.label`.
        continuous  the same two terms weighted by `score_feature` and 1 - score; the generator is
                    conditioned on that score.
    contrast: which f(s, a) the loss trains.
        generator   the generator's own implicit reward (Diffusion-DPO): f = bound * tanh(beta * (e_ref - e) / bound),
                    e = the generator's Karras-weighted denoising error of chunk a given s (teacher stage: the EDM
                    denoiser; distill stage: the one-step head g(x_t, t, sigma_min)), e_ref the same error of the
                    `reference`. A proxy of log p_theta(a|s) - log p_ref(a|s), so the gradients shape the POLICY.
        critic      a separate MLP critic f(s, a) (its gradients stop in the critic, so the generator trains as
                    without it; decoding can use it).
        both        the two losses summed.
        none        no contrastive loss: the labels only condition the generator (`label_conditioning`), select the
                    ambient samples (`ambient_sigma_min`) or weight the loss (`quality_weighted_loss`).
    A sample is labelled good when its quality is >= `annotation.labels.GOOD_THRESHOLD` (0.5).
    """

    # ------------------------------------------------------------------------------------------------ contrast
    mode: str = "off"
    # Per-frame column read as the continuous quality in [0, 1] by mode=continuous: `quality.score` (the paper's
    # normalised consensus score) or `quality.strength` (the trajectory-consensus strength).
    score_feature: str = "quality.score"
    contrast: str = "generator"
    # Reference of the generator's implicit reward: a trained network queried in distribution, without gradients.
    #   amateur        the generator itself under the "bad" condition (needs label conditioning);
    #   unconditional  the generator's unconditional branch (condition dropped; trained by `label_dropout` > 0);
    #   frozen         a snapshot of the generator taken after `reference_warmup_steps` teacher steps, when the
    #                  contrast starts; in the distill stage the teacher. Both are queried with their denoiser head
    #                  g(x, sigma, sigma);
    #   ema            the EMA generator (a moving reference; it cannot score decoding candidates).
    # amateur, unconditional and ema are queried with the scored network's head. None: "amateur" when the
    # generator is quality-conditioned, else "frozen" (policy/scoring_choice.py decides which networks score).
    reference: str | None = None
    # Optimizer steps of the teacher stage with denoising alone before the "frozen" reference is snapshot and the
    # generator's contrast starts; an integer >= 1. Only read with reference=frozen in the teacher stage.
    reference_warmup_steps: int = 200
    # Weight of the generator's contrastive loss in the teacher stage's total loss; >= 0 (0 = not trained).
    generator_weight: float = 0.1
    # Weight of the generator's contrastive loss in the distill stage; >= 0. None: 0 with an "amateur" or
    # "unconditional" reference (the student distils the contrastively trained teacher, whose f then scores the
    # decoding candidates), else `generator_weight`.
    distill_generator_weight: float | None = None
    # Inverse temperature of the implicit reward, per unit of mean Karras-weighted squared error; > 0.
    beta: float = 20.0
    # Bound of the implicit reward, |f| <= reward_bound; > 0. Once a bad chunk's error is ~reward_bound / beta above
    # the reference's its push saturates (tanh), so pushing bad chunks away cannot wreck the denoising loss.
    reward_bound: float = 2.0
    # Noise levels of the generator's contrast: the DSM loss's log-normal sigmas (p_mean, p_std) restricted to
    # [min_sigma, max_sigma] by inverse-CDF sampling (no draw piles up at a bound), in normalised action units,
    # sigma_min <= min_sigma < max_sigma <= sigma_max. Near the data the denoising error measures a chunk's local
    # likelihood; at high noise the contrast would pull the denoiser away from the conditional mean it must predict
    # there. min_sigma None: the schedule's sigma_min.
    min_sigma: float | None = None
    max_sigma: float = 0.5
    # The separate critic (contrast=critic|both): its loss weight in the total loss (>= 0; 0 leaves it untrained;
    # under AdamW other values barely change the critic's own steps and set its share in training a shared image
    # encoder), the hidden widths of the MLP f(s, a), and the extra negatives per observation drawn from the
    # generator (0 = only the other chunks of the batch; each > 0 costs one no-grad generator sampling per step).
    critic_weight: float = 1.0
    critic_hidden_dims: tuple[int, ...] = (256, 256)
    critic_sampled_negatives: int = 0

    # ----------------------------------------------------------------------------------------------- negatives
    # Candidates of each observation for the generator's loss: its own chunk and this many negatives, >= 1 (each
    # costs one generator pass with gradients and one reference pass, per loaded sample).
    generator_negatives: int = 1
    # Where the negatives of observation s_i come from, and the loss form:
    #   batch       the chunks of the next samples of the (shuffled) batch, i.e. of other states; eq. 3.5's softmax
    #               over [own, negatives]: a good own chunk is pulled above them (which pushes them down under s_i),
    #               a bad one pushed below them (the gradient of the push stops at the other chunks: it lowers the
    #               bad own chunk alone).
    #   noised      same-state: the own chunk plus temporally correlated noise (`negative_noise`), made on the fly;
    #   neighbours  same-state: the chunks of bad demonstrations of other episodes at the observations nearest to s_i,
    #               each input group (agent position, block keypoints) weighing the same in the distance (an index
    #               built once per dataset by the `nearest_bad_chunks` processor step); when every bad frame is in
    #               one episode, its frames get noised negatives (a logged warning).
    #   With same-state negatives every negative is bad, so the loss is q * pull + (1 - q) * push_own with
    #   pull = -log softmax(f(s_i, [own, negatives]))_own (the own chunk above its bad negatives, which are pushed
    #   down) and push_own = -log sigmoid(-f(s_i, own)) (a bad own chunk pushed below the reference alone): no term
    #   pulls any chunk but a good own chunk up. infonce (q = 1) with noised negatives needs no labels.
    negatives: str = "batch"
    # Noise of the "noised" negatives, annotation/noise.py's generators: "ou" (Ornstein-Uhlenbeck, theta 0.15 per
    # step) or "bias" (a random offset held 10 steps); `negative_noise_std` (> 0) is the stationary std / offset
    # length in normalised action units (Push-T: 0.08 is about the corruption's 20 px on its ~500 px action range).
    negative_noise: str = "ou"
    negative_noise_std: float = 0.08

    # ----------------------------------------------------------------------------------- labels in imitation
    # Condition the generator on quality (an "expert" and an "amateur" in one network, as in classifier-free
    # guidance). Only read with labels (mode=binary|continuous).
    label_conditioning: bool = True
    # Probability in [0, 1) of dropping the quality condition of a training sample (trains the unconditional
    # branch). None: 0.2 when the generator is quality-conditioned, else 0.
    label_dropout: float | None = None
    # Weight each sample's denoising / distillation loss by its quality, floored at `min_sample_weight` (in [0, 1]),
    # the weights divided by their batch mean: the imitation terms average sum(w l) / sum(w), so their scale against
    # the contrast does not move with the share of bad samples.
    quality_weighted_loss: bool = False
    min_sample_weight: float = 0.1
    # Least share, in [0, 1), of each training batch (both stages) made of good-labelled frames (quality >= 0.5):
    # in a batch with fewer, random bad rows are replaced by good frames drawn uniformly from the training dataset
    # (the `good_frame_batches` processor step, policy/good_frames.py). With 10 good demos of 206 LeRobot's uniform
    # sampler gives about one good row in twenty; 0.5 gives the good samples half of every batch. 0 = the batches as
    # sampled.
    # Needs labels (mode=binary|continuous).
    good_batch_fraction: float = 0.0
    # true: add the training dataset's share p of good-labelled frames to good_batch_fraction, the least good share
    # of each batch then min(good_batch_fraction + p, 0.95) (policy/good_frames.py): near good_batch_fraction when
    # good demos are scarce, near good-only filtering when they are plentiful. Needs good_batch_fraction > 0.
    good_batch_adds_good_share: bool = False

    # ------------------------------------------------------------------------------------------------- ambient
    # Ambient baseline (Ambient Diffusion Policy): bad-labelled samples enter the denoising loss (and a student's
    # CTM loss, by its start time t) only at sigma >= ambient_sigma_min (in (sigma_min, sigma_max]), where their
    # noised distribution matches the good one, and, if set, also at sigma <= ambient_sigma_max_low (in
    # [sigma_min, ambient_sigma_min), the low-noise variant). None: off (every sample at every sigma). Needs labels,
    # and nothing that queries the "bad" branch (guidance, the amateur reference), which it leaves untrained below.
    ambient_sigma_min: float | None = None
    ambient_sigma_max_low: float | None = None
    # How a bad-labelled sample gets its denoising-loss sigma under ambient training: "masked" draws it as every
    # sample's (log-normal, p_mean / p_std) and drops the draws outside the range above, so about two in three
    # bad rows train nothing at ambient_sigma_min = 0.5; "in_range" draws it from that log-normal restricted to
    # [ambient_sigma_min, sigma_max], so every bad row trains (needs ambient_sigma_min and no ambient_sigma_max_low).
    # The good rows and a student's CTM times are drawn as before either way.
    ambient_sigmas: str = "masked"
    # true: ambient training with the contrast of guidance (needs ambient_sigma_min, label_conditioning and
    # ambient_sigmas=masked). A bad-labelled sample trains the "good" branch at sigma >= ambient_sigma_min (its
    # ambient use) and the "bad" branch below it, and guidance (guidance_weight) acts only below ambient_sigma_min,
    # where that branch is trained: the bad demos pull the policy at high noise and push it away at low noise. A
    # student keeps the ambient mask (its bad rows' losses at t >= ambient_sigma_min only). false: a bad sample
    # trains its own "bad" branch at sigma >= ambient_sigma_min only, and nothing may query that branch.
    ambient_guidance: bool = False

    # ------------------------------------------------------------------------------------------------ guidance
    # Guidance weight w >= 0 of the amateur branch: D = D(x, sigma | good) + w (D(x, sigma | good) - D(x, sigma |
    # bad)), in the teacher's Heun sampler and in the distill stage, whose student distils its "good" map from the
    # guided teacher ODE (CTM) and regresses it onto the guided D (DSM) at every sample: the one-step student
    # carries the guidance at no decoding cost. 0 = off. Needs label conditioning.
    guidance_weight: float = 0.0

    def __post_init__(self):
        # draccus reads command-line values as YAML, where a bare `off` is the boolean false.
        if self.mode in (False, "False"):
            self.mode = "off"


@dataclass
class DecodingConfig:
    """Contrastive decoding at inference (paper sections 2 and 3.3).

    N candidate chunks come from ONE batched generator pass; candidates whose consensus density (a Gaussian
    kernel over the distances to the other candidates, bandwidth = the median pairwise distance among those
    others, so an outlier cannot widen its own kernel; N = 2: both kept) is below `alpha` times the best density
    are discarded (the plausibility constraint of contrastive decoding for text), and the kept candidate with the
    highest contrast score is executed.
    """

    # N, the candidate chunks per decision, >= 1; 1 means plain sampling. None: 4 (`DEFAULT_NUM_CANDIDATES`) with a
    # contrast, 1 without one (nothing to decode with).
    num_candidates: int | None = None
    # Plausibility threshold in (0, 1]: keep candidates with density >= alpha * max density.
    alpha: float = 0.1
    # generator: the generator's own implicit reward f (see ContrastiveConfig.contrast; needs a fixed reference,
    # any but "ema"); critic: the MLP critic; both: the sum of the two, each standardised over the candidates.
    # None: "generator" when the generator's f can score (it is trained, against a fixed reference), else "critic".
    score: str | None = None
    # Noise level (> 0, normalised action units) at which the generator's f reconstructs each candidate (one noise
    # draw shared by the candidates).
    generator_sigma: float = 0.5
    # Noise draws (>= 1) the generator's score is averaged over, all in one batched pass of 2 * N * score_draws
    # chunks.
    score_draws: int = 2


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

    # ------------------------------------------------------------------------------------ inputs and chunking
    # Observation frames per decision, actions per chunk, and actions executed per chunk (in [1, horizon -
    # n_obs_steps + 1]); Diffusion Policy's Push-T values. horizon must be a multiple of the U-Net's downsampling.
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

    # -------------------------------------------------------------------------------------- teacher / student
    # Training stage: "teacher" trains the EDM denoiser; "distill" trains the one-step student from the teacher at
    # `teacher_path` (a `pretrained_model` folder of a teacher run, or the Hub repo id it was pushed to).
    stage: str = "teacher"
    teacher_path: str | None = None
    # Distill stage: weights (>= 0) of the CTM and the DSM terms in the total loss.
    ctm_weight: float = 1.0
    dsm_weight: float = 1.0
    # CTM intermediate time u between the student's t and s: "uniform" = anywhere on the grid in [s, t) (the CTM
    # paper), so the target is mostly the teacher's own ODE solution; "neighbour" = the grid bin after t (one
    # teacher step, as Consistency Policy), which bootstraps from the EMA network.
    ctm_jump: str = "uniform"
    # Heun steps (>= 1) of the teacher ODE solve t -> u in the CTM target (2 teacher passes each, no gradients).
    ctm_teacher_steps: int = 2
    # Decay in [0, 1) of the generator's EMA, which inference uses (warmed up as min(ema_decay, (1 + n) / (10 + n))
    # over the n updates so far).
    ema_decay: float = 0.999
    # Inference: student steps (>= 1; 1 = one network pass sigma_max -> sigma_min; more = chaining), and the Heun
    # steps (>= 1, 2 network passes each) when sampling with a teacher-stage checkpoint.
    inference_steps: int = 1
    teacher_inference_steps: int = 10

    # ------------------------------------------------------------------------------------------------ network
    # 1-D temporal conditional U-Net (LeRobot's DiffusionConditionalUnet1d): channels per level, odd kernel size,
    # GroupNorm groups (dividing every down_dims entry), time-embedding width, FiLM scale modulation, activation
    # checkpointing.
    down_dims: tuple[int, ...] = (64, 128, 256)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 64
    use_film_scale_modulation: bool = True
    gradient_checkpointing: bool = False
    # Vision (cameras only), LeRobot DiffusionConfig's fields and meaning: torchvision backbone, crop (random in
    # training when crop_is_random, centre in eval; None: no crop), GroupNorm instead of BatchNorm (false with
    # pretrained weights), spatial-softmax keypoints (feature size 2 x keypoints per camera), one encoder per camera.
    # Pretrained weights (e.g. "ResNet18_Weights.IMAGENET1K_V1") are downloaded by torchvision; None: random init.
    vision_backbone: str = "resnet18"
    crop_shape: tuple[int, int] | None = (84, 84)
    crop_is_random: bool = True
    pretrained_backbone_weights: str | None = None
    use_group_norm: bool = True
    spatial_softmax_num_keypoints: int = 32
    use_separate_rgb_encoder_per_camera: bool = False

    # ----------------------------------------------------------------------------------------- noise schedule
    # Karras / EDM noise levels in normalised action units: 0 < sigma_min < sigma_max (sigma_min 0.02 as in the
    # Consistency Policy code; EDM uses 0.002), the data std sigma_data, the grid's rho and its number of bins (>= 2).
    sigma_min: float = 0.02
    sigma_max: float = 80.0
    sigma_data: float = 0.5
    rho: float = 7.0
    num_bins: int = 80
    # Log-normal training sigmas of the denoising (DSM) loss: log sigma ~ N(p_mean, p_std^2).
    p_mean: float = -1.2
    p_std: float = 1.2
    # Pseudo-Huber constant of the DSM and CTM losses (> 0); None: 0.00054 * sqrt(horizon * action_dim) (improved
    # consistency training).
    huber_c: float | None = None
    # Noise levels drawn per loaded sample (>= 1; the batch is repeated this many times): more learning per sample
    # when data loading, not compute, is the bottleneck (2-core CPU).
    noise_samples_per_item: int = 4

    # ------------------------------------------------------------------------------------ contrast, decoding
    contrastive: ContrastiveConfig = field(default_factory=ContrastiveConfig)
    decoding: DecodingConfig = field(default_factory=DecodingConfig)

    # ---------------------------------------------------------------------------------------------- optimizer
    # AdamW (weight decay is the paper's L2 regularisation), gradient clipping by norm, and diffusers' LR schedule
    # with its warm-up steps.
    optimizer_lr: float = 1e-3
    optimizer_betas: tuple[float, float] = (0.95, 0.999)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0
    scheduler_name: str = "cosine"
    scheduler_warmup_steps: int = 200

    def __post_init__(self):
        super().__post_init__()
        self._resolve_defaults()
        self._check_values()
        self._check_combinations()

    def _resolve_defaults(self) -> None:
        """Every default that follows other flags (the fields whose default is None), in dependency order: the
        contrast's reference, label dropout, the contrast's lowest sigma, the distill stage's contrast weight, the
        decoding score and N. The networks that score follow from these (policy/scoring_choice.py)."""
        c, d = self.contrastive, self.decoding
        if c.reference is None:
            c.reference = "amateur" if self.uses_quality_condition else "frozen"
        if c.label_dropout is None:
            c.label_dropout = 0.2 if self.uses_quality_condition else 0.0
        if c.min_sigma is None:
            c.min_sigma = self.sigma_min
        if c.distill_generator_weight is None:
            c.distill_generator_weight = 0.0 if scoring_choice(self).self_reference else c.generator_weight
        if d.score is None:
            d.score = "generator" if scoring_choice(self).generator_scores or not self.uses_critic else "critic"
        if d.num_candidates is None:
            d.num_candidates = DEFAULT_NUM_CANDIDATES if self.uses_contrast else 1

    def _check_values(self) -> None:
        """Each flag on its own: raises InvalidFlag naming `--policy.<flag>` and its allowed values."""
        c, d = self.contrastive, self.decoding
        for flag, value, choices in (
            ("stage", self.stage, STAGES),
            ("contrastive.mode", c.mode, CONTRASTIVE_MODES),
            ("contrastive.contrast", c.contrast, CONTRASTS),
            ("contrastive.reference", c.reference, REFERENCES),
            ("contrastive.negatives", c.negatives, NEGATIVE_SOURCES),
            ("contrastive.negative_noise", c.negative_noise, NOISE_KINDS),
            ("contrastive.ambient_sigmas", c.ambient_sigmas, AMBIENT_SIGMAS),
            ("decoding.score", d.score, DECODING_SCORES),
            ("ctm_jump", self.ctm_jump, CTM_JUMPS),
            ("scheduler_name", self.scheduler_name, SCHEDULERS),
        ):
            check_choice(f"policy.{flag}", value, choices)
        positive_int, non_negative = "an integer >= 1", "a number >= 0"
        for flag, value, ok, allowed in (
            ("n_obs_steps", self.n_obs_steps, self.n_obs_steps >= 1, positive_int),
            ("horizon", self.horizon, self.horizon >= 1, positive_int),
            ("drop_n_last_frames", self.drop_n_last_frames, self.drop_n_last_frames >= 0, "an integer >= 0"),
            ("down_dims", list(self.down_dims), len(self.down_dims) > 0 and min(self.down_dims) >= 1,
             "a non-empty list of integers >= 1"),
            ("kernel_size", self.kernel_size, self.kernel_size >= 1 and self.kernel_size % 2 == 1,
             "an odd integer >= 1"),
            ("n_groups", self.n_groups, self.n_groups >= 1 and all(n % self.n_groups == 0 for n in self.down_dims),
             f"an integer >= 1 that divides every down_dims entry {list(self.down_dims)}"),
            ("diffusion_step_embed_dim", self.diffusion_step_embed_dim, self.diffusion_step_embed_dim >= 1,
             positive_int),
            ("sigma_min", self.sigma_min, 0 < self.sigma_min < self.sigma_max,
             f"a number in (0, sigma_max={self.sigma_max})"),
            ("sigma_data", self.sigma_data, self.sigma_data > 0, "a number > 0"),
            ("rho", self.rho, self.rho > 0, "a number > 0"),
            ("num_bins", self.num_bins, self.num_bins >= 2, "an integer >= 2"),
            ("p_std", self.p_std, self.p_std > 0, "a number > 0"),
            ("huber_c", self.huber_c, self.huber_c is None or self.huber_c > 0, "null (automatic) or a number > 0"),
            ("noise_samples_per_item", self.noise_samples_per_item, self.noise_samples_per_item >= 1, positive_int),
            ("ctm_weight", self.ctm_weight, self.ctm_weight >= 0, non_negative),
            ("dsm_weight", self.dsm_weight, self.dsm_weight >= 0, non_negative),
            ("ctm_teacher_steps", self.ctm_teacher_steps, self.ctm_teacher_steps >= 1, positive_int),
            ("ema_decay", self.ema_decay, 0 <= self.ema_decay < 1, "a number in [0, 1)"),
            ("inference_steps", self.inference_steps, self.inference_steps >= 1, positive_int),
            ("teacher_inference_steps", self.teacher_inference_steps, self.teacher_inference_steps >= 1,
             positive_int),
            ("contrastive.critic_weight", c.critic_weight, c.critic_weight >= 0, non_negative),
            ("contrastive.critic_hidden_dims", list(c.critic_hidden_dims),
             all(n >= 1 for n in c.critic_hidden_dims), "a list of integers >= 1"),
            ("contrastive.label_dropout", c.label_dropout, 0 <= c.label_dropout < 1, "a number in [0, 1)"),
            ("contrastive.min_sample_weight", c.min_sample_weight, 0 <= c.min_sample_weight <= 1,
             "a number in [0, 1]"),
            ("contrastive.generator_negatives", c.generator_negatives, c.generator_negatives >= 1, positive_int),
            ("contrastive.generator_weight", c.generator_weight, c.generator_weight >= 0, non_negative),
            ("contrastive.distill_generator_weight", c.distill_generator_weight, c.distill_generator_weight >= 0,
             non_negative),
            ("contrastive.beta", c.beta, c.beta > 0, "a number > 0"),
            ("contrastive.reward_bound", c.reward_bound, c.reward_bound > 0, "a number > 0"),
            ("contrastive.min_sigma", c.min_sigma, self.sigma_min <= c.min_sigma < self.sigma_max,
             f"null (sigma_min) or a number in [sigma_min={self.sigma_min}, sigma_max={self.sigma_max})"),
            ("contrastive.max_sigma", c.max_sigma, c.min_sigma < c.max_sigma <= self.sigma_max,
             f"a number in (contrastive.min_sigma={c.min_sigma}, sigma_max={self.sigma_max}]"),
            ("contrastive.reference_warmup_steps", c.reference_warmup_steps, c.reference_warmup_steps >= 1,
             positive_int),
            ("contrastive.negative_noise_std", c.negative_noise_std, c.negative_noise_std > 0, "a number > 0"),
            ("contrastive.ambient_sigma_min", c.ambient_sigma_min,
             c.ambient_sigma_min is None or self.sigma_min < c.ambient_sigma_min <= self.sigma_max,
             f"null (off) or a number in (sigma_min={self.sigma_min}, sigma_max={self.sigma_max}]"),
            ("contrastive.ambient_sigma_max_low", c.ambient_sigma_max_low,
             c.ambient_sigma_max_low is None or (c.ambient_sigma_min is not None
                                                 and self.sigma_min <= c.ambient_sigma_max_low < c.ambient_sigma_min),
             f"null (off) or a number in [sigma_min={self.sigma_min}, contrastive.ambient_sigma_min="
             f"{c.ambient_sigma_min}) (needs --policy.contrastive.ambient_sigma_min)"),
            ("contrastive.guidance_weight", c.guidance_weight, c.guidance_weight >= 0, non_negative),
            ("contrastive.good_batch_fraction", c.good_batch_fraction, 0 <= c.good_batch_fraction < 1,
             "a number in [0, 1)"),
            ("decoding.score_draws", d.score_draws, d.score_draws >= 1, positive_int),
            ("contrastive.critic_sampled_negatives", c.critic_sampled_negatives, c.critic_sampled_negatives >= 0,
             "an integer >= 0"),
            ("spatial_softmax_num_keypoints", self.spatial_softmax_num_keypoints,
             self.spatial_softmax_num_keypoints >= 1, positive_int),
            ("decoding.num_candidates", d.num_candidates, d.num_candidates >= 1, positive_int),
            ("decoding.alpha", d.alpha, 0 < d.alpha <= 1, "a number in (0, 1]"),
            ("decoding.generator_sigma", d.generator_sigma, d.generator_sigma > 0, "a number > 0"),
            ("optimizer_lr", self.optimizer_lr, self.optimizer_lr > 0, "a number > 0"),
            ("optimizer_betas", list(self.optimizer_betas), all(0 <= b < 1 for b in self.optimizer_betas),
             "two numbers in [0, 1)"),
            ("optimizer_eps", self.optimizer_eps, self.optimizer_eps > 0, "a number > 0"),
            ("optimizer_weight_decay", self.optimizer_weight_decay, self.optimizer_weight_decay >= 0, non_negative),
            ("optimizer_grad_clip_norm", self.optimizer_grad_clip_norm, self.optimizer_grad_clip_norm > 0,
             "a number > 0"),
            ("scheduler_warmup_steps", self.scheduler_warmup_steps, self.scheduler_warmup_steps >= 0,
             "an integer >= 0"),
        ):  # fmt: skip
            check(f"policy.{flag}", value, ok, allowed)

    def _check_combinations(self) -> None:
        """Flags that constrain each other; the message names the flag to change and what it may be."""
        downsampling = 2 ** (len(self.down_dims) - 1)
        check("policy.n_action_steps", self.n_action_steps, 1 <= self.n_action_steps <= self.horizon - self.n_obs_steps + 1,
              f"an integer in [1, horizon - n_obs_steps + 1 = {self.horizon - self.n_obs_steps + 1}]")  # fmt: skip
        check("policy.horizon", self.horizon, self.horizon % downsampling == 0,
              f"a multiple of {downsampling}, the U-Net's downsampling with {len(self.down_dims)} down_dims")  # fmt: skip
        check("policy.use_group_norm", self.use_group_norm, not (self.pretrained_backbone_weights and self.use_group_norm),
              "false with --policy.pretrained_backbone_weights (GroupNorm would replace the pretrained BatchNorm "
              "layers, as in LeRobot's diffusion policy)")  # fmt: skip
        c, d = self.contrastive, self.decoding
        choice = scoring_choice(self)
        check("policy.contrastive.reference", c.reference,
              not (self.uses_generator_contrast and choice.self_reference and not self.uses_quality_condition),
              "frozen|ema without a quality-conditioned generator (amateur|unconditional need --policy.contrastive."
              "mode=binary|continuous and --policy.contrastive.label_conditioning=true)")  # fmt: skip
        check("policy.contrastive.label_dropout", c.label_dropout,
              c.reference != "unconditional" or c.label_dropout > 0,
              "a number in (0, 1) with --policy.contrastive.reference=unconditional (it trains that branch)")  # fmt: skip
        check("policy.contrastive.negatives", c.negatives, c.negatives == "batch" or self.uses_generator_contrast,
              "batch without the generator's contrast (negatives feed --policy.contrastive.contrast=generator|both)")  # fmt: skip
        check("policy.contrastive.negatives", c.negatives, c.negatives != "neighbours" or self.uses_labels,
              "batch|noised with --policy.contrastive.mode=infonce (neighbours are bad-labelled demonstrations: "
              "mode=binary|continuous)")  # fmt: skip
        check("policy.contrastive.ambient_sigma_min", c.ambient_sigma_min,
              c.ambient_sigma_min is None or self.uses_labels,
              "null without labels (the ambient baseline reads them: --policy.contrastive.mode=binary|continuous)")  # fmt: skip
        check("policy.contrastive.ambient_sigmas", c.ambient_sigmas,
              c.ambient_sigmas == "masked" or (c.ambient_sigma_min is not None and c.ambient_sigma_max_low is None),
              "masked unless --policy.contrastive.ambient_sigma_min is set and ambient_sigma_max_low is not (in_range "
              "draws a bad sample's sigma from [ambient_sigma_min, sigma_max])")  # fmt: skip
        check("policy.contrastive.good_batch_adds_good_share", c.good_batch_adds_good_share,
              not c.good_batch_adds_good_share or c.good_batch_fraction > 0,
              "false unless --policy.contrastive.good_batch_fraction > 0 (the share it adds to)")  # fmt: skip
        check("policy.contrastive.good_batch_fraction", c.good_batch_fraction,
              c.good_batch_fraction == 0 or self.uses_labels,
              "0 without labels (good frames are the good-labelled ones: --policy.contrastive.mode=binary|continuous)")  # fmt: skip
        check("policy.contrastive.ambient_guidance", c.ambient_guidance,
              not c.ambient_guidance or (c.ambient_sigma_min is not None and self.uses_quality_condition
                                         and c.ambient_sigmas == "masked" and c.ambient_sigma_max_low is None),
              "false unless --policy.contrastive.ambient_sigma_min is set with a quality-conditioned generator "
              "(mode=binary|continuous, label_conditioning=true), ambient_sigmas=masked and no ambient_sigma_max_low "
              "(it trains the bad branch below ambient_sigma_min)")  # fmt: skip
        # The ambient baseline never trains the "bad" branch below ambient_sigma_min: nothing may query it there.
        # With ambient_guidance it trains it only there, and guidance queries it only there.
        guides = c.guidance_weight > 0 and not c.ambient_guidance
        queries_amateur = guides or (self.uses_generator_contrast and c.reference == "amateur")
        check("policy.contrastive.ambient_sigma_min", c.ambient_sigma_min,
              c.ambient_sigma_min is None or not (self.uses_quality_condition and queries_amateur),
              "null with the amateur branch queried (--policy.contrastive.guidance_weight > 0 or reference=amateur: "
              "ambient training leaves that branch untrained below ambient_sigma_min); use ambient with "
              "--policy.contrastive.label_conditioning=false, or with reference=frozen and guidance_weight=0, or "
              "with ambient_guidance=true and contrast=none (guidance only)")  # fmt: skip
        check("policy.contrastive.guidance_weight", c.guidance_weight,
              c.guidance_weight == 0 or self.uses_quality_condition,
              "0 without a quality-conditioned generator (guidance needs --policy.contrastive.mode=binary|continuous "
              "and --policy.contrastive.label_conditioning=true)")  # fmt: skip
        if d.num_candidates > 1:
            check("policy.decoding.num_candidates", d.num_candidates, self.uses_contrast,
                  "1 with --policy.contrastive.mode=off or --policy.contrastive.contrast=none (contrastive decoding "
                  f"needs what --policy.contrastive.mode={'|'.join(CONTRASTIVE_MODES[1:])} trains)")  # fmt: skip
            check("policy.decoding.score", d.score, d.score == "generator" or self.uses_critic,
                  "generator, or critic|both with --policy.contrastive.contrast=critic|both (no critic is trained)")  # fmt: skip
            check("policy.decoding.score", d.score, d.score == "critic" or choice.generator_scores,
                  "critic, or generator|both with --policy.contrastive.contrast=generator|both and "
                  "--policy.contrastive.reference=amateur|unconditional|frozen (the EMA is the inference network itself)")  # fmt: skip

    @property
    def guidance_sigma_bound(self) -> float | None:
        """The noise level below which guidance acts: `ambient_sigma_min` under `ambient_guidance` (where the bad
        branch is trained), None (every level) otherwise."""
        c = self.contrastive
        return c.ambient_sigma_min if c.ambient_guidance else None

    @property
    def uses_labels(self) -> bool:
        """True when training reads `quality.*` labels from an annotated dataset."""
        return self.contrastive.mode in ("binary", "continuous")

    @property
    def quality_feature(self) -> str:
        """The per-frame quality the labelled modes read: `quality.label` (binary) or `contrastive.score_feature`."""
        return "quality.label" if self.contrastive.mode == "binary" else self.contrastive.score_feature

    @property
    def uses_quality_condition(self) -> bool:
        """True when the generator is conditioned on demonstration quality."""
        return self.uses_labels and self.contrastive.label_conditioning

    @property
    def uses_contrast(self) -> bool:
        """True when a contrastive loss is trained (the generator's, the critic's or both)."""
        return self.contrastive.mode != "off" and self.contrastive.contrast != "none"

    @property
    def uses_critic(self) -> bool:
        """True when a separate MLP critic f(s, a) is trained."""
        return self.uses_contrast and self.contrastive.contrast in ("critic", "both")

    @property
    def uses_generator_contrast(self) -> bool:
        """True when the generator's own implicit reward is trained contrastively (its gradients shape the policy)."""
        return self.uses_contrast and self.contrastive.contrast in ("generator", "both")

    @property
    def generator_contrast_weight(self) -> float:
        """This stage's weight of the generator's contrastive loss (0 when it is not trained)."""
        if not self.uses_generator_contrast:
            return 0.0
        c = self.contrastive
        return c.generator_weight if self.stage == "teacher" else c.distill_generator_weight

    @property
    def scores_with_teacher(self) -> bool:
        """True when a student's decoding scores candidates with the frozen teacher's f (policy/scoring_choice.py)."""
        return scoring_choice(self).decoding.scored == "teacher"

    @property
    def uses_frozen_reference(self) -> bool:
        """True when the generator's reward needs a frozen snapshot of its weights (teacher stage)."""
        return scoring_choice(self).frozen_snapshot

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
            if self.crop_shape is not None and any(
                c > d for c, d in zip(self.crop_shape, feature.shape[1:], strict=True)
            ):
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
