"""The Push-T comparison grid: training profiles, variants, and the lerobot-train / lerobot-eval flags.

Setting (b): the 206 human demos plus corrupted copies of a third of them; setting (a): the 206 clean demos.
Every variant trains an EDM teacher, then distils it into the one-step consistency student (the shipped policy),
with the same seed and the same number of optimizer steps per stage, and its student is evaluated on the same
env seeds with N = 1 and (contrastive modes) the default N of contrastive decoding. The peer, LeRobot's own
`diffusion` policy, trains on b_vanilla's data for b_vanilla's measured wall-clock budget instead
(`peer_steps`).
"""

from __future__ import annotations

import dataclasses
import math
import shlex
from dataclasses import dataclass, field

TRAIN_SEED = 1000
# lerobot-eval seeds episode i of a run with `--seed` + i, so every evaluation sees the same initial states.
EVAL_SEED = 100_000
# The policy's default N (configuration_contrastive_consistency.DEFAULT_NUM_CANDIDATES), passed explicitly so the
# command sheets state it.
DECODING_N = 4
# Flags of the distillation stage on CPU: one noise level per sample (the student learns from the teacher's ODE,
# not from more data), a short warm-up (the measured recipe of benchmarks/distillation.py) and a fast EMA: the EMA
# is the CTM target and the inference network, and on a 1000-step budget a slow one lags the student. Measured on
# the main job's binary teacher (avg_max_reward 0.650, 1000 CTM steps, N = 1, 50 episodes): ema_decay 0.999
# (the default, continuing the teacher's update count) 0.505, 0.95 0.673, 0.9 0.730.
CPU_DISTILL_POLICY = {"noise_samples_per_item": "1", "scheduler_warmup_steps": "20", "ema_decay": "0.9"}


@dataclass(frozen=True)
class Profile:
    """A training / evaluation budget shared by all variants."""

    name: str
    teacher_steps: int
    distill_steps: int
    batch_size: int
    num_workers: int
    eval_episodes: int
    eval_batch_size: int
    device: str = "cpu"
    # lerobot-eval's async (forkserver) envs; off in the micro profile, where their start (~13 s, a second import of
    # LeRobot in the server) outweighs 2 episodes. tests/test_lerobot_integration.py runs the async path.
    eval_async_envs: bool = True
    # gym-pusht's episode length in steps (`--env.episode_length`; None: LeRobot's 300). The micro profile's 50 keep
    # its plumbing checks and save ~1.5 CPU-s per evaluation of its untrained policies, which never finish early.
    eval_episode_length: int | None = None
    # --policy.* flags (network size, noise levels per sample, optimizer, schedule) of every variant's teacher...
    policy: dict[str, str] = field(default_factory=dict)
    # ... and what the distillation stage changes of them.
    distill_policy: dict[str, str] = field(default_factory=dict)
    # --policy.* flags of the LeRobot `diffusion` peer and the steps of its throughput calibration run.
    peer_policy: dict[str, str] = field(default_factory=dict)
    peer_calibration_steps: int = 100
    # Upper bound on the peer's steps (plumbing profiles only: the micro b_vanilla's wall time is start-up).
    peer_max_steps: int | None = None
    log_freq: int = 100

    def steps(self, stage: str) -> int:
        return self.teacher_steps if stage == "teacher" else self.distill_steps

    def policy_flags(self, stage: str = "teacher") -> list[str]:
        flags = {**self.policy, **(self.distill_policy if stage == "distill" else {})}
        return [f"--policy.{key}={value}" for key, value in flags.items()]


# The peer's network and chunking follow LeRobot's Push-T diffusion model (horizon 16, 2 observations, 8 actions
# executed) with the grid's U-Net widths; sampling: DDIM with 10 steps (LeRobot's default is 100 DDPM steps, 12x
# the 2 x 4 network passes of our teacher, and DDIM 10 is what Diffusion Policy evaluates with). Optimizer: the
# grid's lr and warm-up, not LeRobot's 1e-4 / 500 made for 100k+ steps, so the short budget does not handicap it.
_PEER = {"horizon": "16", "n_obs_steps": "2", "n_action_steps": "8", "noise_scheduler_type": "DDIM",
         "num_inference_steps": "10"}  # fmt: skip

PROFILES = {
    # Plumbing only (CI): a few steps on a handful of episodes, 2 eval episodes.
    "micro": Profile(
        "micro", teacher_steps=4, distill_steps=2, batch_size=8, num_workers=0, eval_episodes=2,
        eval_batch_size=2, eval_async_envs=False, eval_episode_length=50, log_freq=1,
        policy={"down_dims": "[16,32]", "diffusion_step_embed_dim": "16", "noise_samples_per_item": "1",
                "teacher_inference_steps": "2", "scheduler_warmup_steps": "1",
                "contrastive.critic_hidden_dims": "[32]"},
        peer_policy={**_PEER, "down_dims": "[16,32]", "diffusion_step_embed_dim": "16", "num_inference_steps": "2",
                     "scheduler_warmup_steps": "1"},
        peer_calibration_steps=3,
        peer_max_steps=4,
    ),
    # 2-core CPU, variants in pairs with one thread each (configs/README.md): a light U-Net, 4 noise levels per
    # loaded sample for the teacher (a 1000-step teacher reached 0.835 on the clean demos), then 1000
    # CTM steps (a 1000-step distillation reached 0.678 at N = 1, 200 steps 0.462).
    "cpu": Profile(
        "cpu", teacher_steps=1000, distill_steps=1000, batch_size=64, num_workers=0, eval_episodes=100,
        eval_batch_size=50,
        policy={"down_dims": "[32,64,128]", "noise_samples_per_item": "4", "optimizer_lr": "1e-3",
                "scheduler_warmup_steps": "100", "teacher_inference_steps": "4"},
        distill_policy=CPU_DISTILL_POLICY,
        peer_policy={**_PEER, "down_dims": "[32,64,128]", "optimizer_lr": "1e-3", "scheduler_warmup_steps": "100"},
    ),
    # Paper scale: Diffusion Policy's Push-T U-Net, 500 epochs of the setting-(b) dataset at batch 256
    # (~34.2k frames -> 134 steps/epoch), then a consistency distillation of 100 epochs.
    "gpu": Profile(
        "gpu", teacher_steps=67_000, distill_steps=13_400, batch_size=256, num_workers=8, eval_episodes=100,
        eval_batch_size=50, device="cuda", log_freq=500,
        policy={"down_dims": "[256,512,1024]", "diffusion_step_embed_dim": "128", "noise_samples_per_item": "1",
                "optimizer_lr": "1e-4", "scheduler_warmup_steps": "500", "ema_decay": "0.9999",
                "teacher_inference_steps": "10"},
        # The CTM target solves the teacher's ODE with as many Heun steps as the teacher samples with: on CPU, the
        # default 2 kept the clean-demo student at 84 % of its 10-Heun teacher, 10 steps at 96 %
        # (benchmarks/results/student_gap.md); the extra passes have no gradients and the GPU run is loader-bound.
        distill_policy={"ctm_teacher_steps": "10"},
        peer_policy={**_PEER, "down_dims": "[256,512,1024]", "optimizer_lr": "1e-4", "scheduler_warmup_steps": "500"},
        peer_calibration_steps=300,
    ),
}  # fmt: skip


def distill_profile(profile: Profile, steps: int) -> Profile:
    """`profile` with a `steps`-step distillation using the CPU distillation flags (benchmarks' recipe)."""
    return dataclasses.replace(profile, distill_steps=steps, distill_policy={**profile.distill_policy,
                                                                             **CPU_DISTILL_POLICY})  # fmt: skip


@dataclass(frozen=True)
class Variant:
    """One trained policy; `decodings` are the N values its student is evaluated with (no retraining needed).

    `data`: key of the dataset it trains on when not the setting's (see `datasets.RECIPES`); `flags`: extra --policy.* flags of both
    stages; `policy_type` "diffusion" is LeRobot's peer (one stage, no decoding, `decodings` = (None,)); `seed`:
    lerobot-train's `--seed` of every stage; `good_only`: trains on the consensus-good episodes of its dataset;
    `intact_only`: on the truly intact ones (its meta/corruption.json), the oracle of good-only.
    """

    name: str
    setting: str  # "a" (clean demos), "b" (demos + corrupted copies), "c" (demos corrupted in place), "d" (scarce good)
    label: str
    mode: str = "off"
    good_only: bool = False
    decodings: tuple[int | None, ...] = (1,)
    flags: tuple[str, ...] = ()
    policy_type: str = "contrastive_consistency"
    data: str | None = None
    seed: int = TRAIN_SEED
    intact_only: bool = False

    @property
    def dataset(self) -> str:
        """Key of the dataset it trains on: `data`, else the setting's (annotated when labels are read)."""
        if self.data:
            return self.data
        if self.setting == "a":
            return "clean_annotated" if self.mode != "off" else "clean"
        return "mixed_annotated"

    @property
    def is_peer(self) -> bool:
        return self.policy_type == "diffusion"


def _contrastive(name: str, setting: str, label: str, mode: str, data: str | None = None,
                 flags: tuple[str, ...] = ()) -> Variant:  # fmt: skip
    return Variant(name, setting, label, mode=mode, decodings=(1, DECODING_N), flags=flags, data=data)


SETTING_B = (
    Variant("b_vanilla", "b", "vanilla BC (all demos)"),
    Variant("b_good_only", "b", "BC on consensus-good demos", good_only=True),
    _contrastive("b_binary", "b", "contrastive, binary labels", "binary"),
    _contrastive("b_continuous", "b", "contrastive, continuous scores", "continuous"),
)
# LeRobot's `diffusion` policy on b_vanilla's data, for the wall-clock time b_vanilla's teacher + student took.
PEER = Variant(
    "b_diffusion", "b", "LeRobot diffusion (b_vanilla's wall clock)", decodings=(None,), policy_type="diffusion"
)
PEER_BUDGET_OF = "b_vanilla"
# Run after setting (b), before setting (a) (or alone with --only): the same budget as b_binary, one thing
# changed each; old labels first (the labels' downstream check).
ABLATIONS = (
    _contrastive("b_binary_old_labels", "b", "binary, old label defaults", "binary", data="mixed_annotated_old"),
    Variant("b_bias_vanilla", "b", "vanilla BC, held-bias copies", data="bias_annotated"),
    _contrastive("b_bias_binary", "b", "binary, held-bias copies", "binary", data="bias_annotated"),
    _contrastive(
        "b_binary_critic", "b", "binary, separate MLP critic", "binary", flags=("--policy.contrastive.contrast=critic",)
    ),  # fmt: skip
)


def setting_a(best_mode: str) -> tuple[Variant, ...]:
    """Setting (a): vanilla and the best contrastive mode of setting (b)."""
    return (
        Variant("a_vanilla", "a", "vanilla BC (clean demos)"),
        _contrastive(f"a_{best_mode}", "a", f"contrastive, {best_mode}", best_mode),
    )


def all_variants(best_mode: str) -> tuple[Variant, ...]:
    """Every variant of the grid, in the order the runner prefers them."""
    return (*SETTING_B, PEER, *setting_a(best_mode), *ABLATIONS)


def run_name(variant: str, num_candidates: int | None, teacher: bool = False) -> str:
    """Name of one evaluation (its folder under evals/ and its row in the report): `<variant>_N<n>` for a student,
    `<variant>_teacher` for its teacher (4 Heun steps, N = 1), `<variant>` for the peer (no decoding)."""
    if teacher:
        return f"{variant}_teacher"
    return variant if num_candidates is None else f"{variant}_N{num_candidates}"


def _common(profile: Profile, repo_id: str, root: str, output_dir: str, steps: int | str, log_freq: int,
            seed: int = TRAIN_SEED) -> list[str]:  # fmt: skip
    return [
        f"--dataset.repo_id={repo_id}", f"--dataset.root={root}", f"--policy.device={profile.device}",
        "--policy.push_to_hub=false", f"--output_dir={output_dir}", f"--steps={steps}",
        f"--batch_size={profile.batch_size}", f"--num_workers={profile.num_workers}", "--wandb.enable=false",
        f"--seed={seed}", f"--log_freq={log_freq}", "--save_freq=1000000000",
    ]  # fmt: skip


def _episodes_flag(episodes: list[int] | None) -> list[str]:
    return [] if episodes is None else [f"--dataset.episodes=[{','.join(map(str, episodes))}]"]


def train_command(
    variant: Variant,
    profile: Profile,
    repo_id: str,
    root: str,
    output_dir: str,
    stage: str,
    episodes: list[int] | None = None,
    teacher_path: str | None = None,
) -> list[str]:
    """The stock `lerobot-train` command line of one stage ("teacher" or "distill") of a variant.

    The distill stage needs `teacher_path` (the teacher's `checkpoints/last/pretrained_model`).
    """
    if variant.is_peer:
        raise ValueError(f"{variant.name} is LeRobot's diffusion peer: build its command with peer_command")
    if stage == "distill" and not teacher_path:
        raise ValueError(f"{variant.name}: the distill stage needs the teacher's checkpoint (teacher_path)")
    cmd = ["lerobot-train", "--policy.type=contrastive_consistency",
           *_common(profile, repo_id, root, output_dir, profile.steps(stage), profile.log_freq, variant.seed),
           f"--policy.stage={stage}", *profile.policy_flags(stage)]  # fmt: skip
    if variant.mode != "off":  # off is the default (and a bare `off` is YAML's false to draccus)
        cmd.append(f"--policy.contrastive.mode={variant.mode}")
    cmd += list(variant.flags)
    if teacher_path:
        cmd.append(f"--policy.teacher_path={teacher_path}")
    return cmd + _episodes_flag(episodes)


def peer_command(profile: Profile, repo_id: str, root: str, output_dir: str, steps: int | str,
                 seed: int = TRAIN_SEED) -> list[str]:  # fmt: skip
    """The stock `lerobot-train` command line of LeRobot's `diffusion` policy (state inputs: the datasets'
    observation.state + observation.environment_state) for `steps` optimizer steps."""
    return ["lerobot-train", "--policy.type=diffusion",
            *_common(profile, repo_id, root, output_dir, steps, profile.log_freq, seed),
            *[f"--policy.{key}={value}" for key, value in profile.peer_policy.items()]]  # fmt: skip


def peer_steps(budget_s: float, calibration_wall_s: float, calibration_steps: int, steps_per_s: float) -> int:
    """Optimizer steps of the peer that fill `budget_s` seconds of lerobot-train wall time.

    A calibration run of `calibration_steps` steps took `calibration_wall_s` in all and trained at `steps_per_s`
    (measured between its progress updates, so start-up excluded); its overhead (start-up, data loading, saving)
    = wall - steps / rate is paid once by the real run too, so steps = (budget - overhead) * rate, at least 1.
    """
    if steps_per_s <= 0 or budget_s <= 0:
        raise ValueError(f"need a positive budget and rate, got {budget_s} s and {steps_per_s} steps/s")
    overhead = max(0.0, calibration_wall_s - calibration_steps / steps_per_s)
    return max(1, math.floor((budget_s - overhead) * steps_per_s))


# lerobot-eval always renders 10 episodes to mp4; at 96 x 96 instead of 384 x 384 a 50-episode evaluation of the
# main job's student takes 69 s instead of 98 s (same scores: the policy reads the state, not the frames).
SMALL_VIDEOS = ("--env.visualization_width=96", "--env.visualization_height=96")


def eval_command(
    checkpoint: str, profile: Profile, num_candidates: int | None, output_dir: str, seed: int = EVAL_SEED
) -> list[str]:
    """The stock `lerobot-eval` command line: gym-pusht, state observations, env seeds seed..seed+episodes-1.

    `num_candidates` None: no decoding flag (LeRobot's diffusion peer has none).
    """
    cmd = [
        "lerobot-eval", f"--policy.path={checkpoint}", "--env.type=pusht",
        "--env.obs_type=environment_state_agent_pos", f"--eval.n_episodes={profile.eval_episodes}",
        f"--eval.batch_size={profile.eval_batch_size}",
        f"--policy.device={profile.device}", f"--seed={seed}", f"--output_dir={output_dir}", *SMALL_VIDEOS,
        *([] if profile.eval_async_envs else ["--eval.use_async_envs=false"]),
        *([] if profile.eval_episode_length is None else [f"--env.episode_length={profile.eval_episode_length}"]),
    ]  # fmt: skip
    return cmd + ([] if num_candidates is None else [f"--policy.decoding.num_candidates={num_candidates}"])


def good_episodes_arg(root: str) -> str:
    """Shell text of the `--dataset.episodes` flag holding the annotator's good-episode list of dataset `root`."""
    path = f"{root}/meta/quality/good_episodes.json"
    return f"--dataset.episodes=$(python -c \"import json;print(json.load(open('{path}')))\" | tr -d ' ')"


def intact_episodes_arg(root: str) -> str:
    """Shell text of the `--dataset.episodes` flag holding the intact episodes of dataset `root` (the ground truth
    of `lerobot-contrastive-corrupt`, its meta/corruption.json)."""
    path = f"{root}/meta/corruption.json"
    return (
        f"--dataset.episodes=$(python -c \"import json;print([e['episode_index'] for e in "
        f"json.load(open('{path}'))['episodes'] if not e['corrupted']])\" | tr -d ' ')"
    )


def variant_sheet(variant: Variant, profile: Profile, data_dir: str, run_dir: str, eval_dir: str,
                  eval_seed: int = EVAL_SEED) -> list[str]:  # fmt: skip
    """Markdown lines (a heading and a bash block) of a variant's lerobot-train and lerobot-eval commands: runs in
    `run_dir`/<stage>, evaluations in `eval_dir`/<run name>."""
    root = f"{data_dir}/{variant.dataset}"
    lines = [f"## {variant.name}: {variant.label}", "", "```bash"]
    if variant.is_peer:
        cmds = [peer_command(profile, f"local/cmp_{variant.dataset}", root, f"{run_dir}/train", "STEPS", variant.seed)]
        checkpoint = f"{run_dir}/train/checkpoints/last/pretrained_model"
    else:
        teacher = f"{run_dir}/teacher/checkpoints/last/pretrained_model"
        cmds = [train_command(variant, profile, f"local/cmp_{variant.dataset}", root, f"{run_dir}/{stage}", stage,
                              None, path) for stage, path in (("teacher", None), ("distill", teacher))]  # fmt: skip
        checkpoint = f"{run_dir}/distill/checkpoints/last/pretrained_model"
    for cmd in cmds:
        quoted = (
            [shlex.quote(arg) for arg in cmd]
            + ([good_episodes_arg(root)] if variant.good_only else [])
            + ([intact_episodes_arg(root)] if variant.intact_only else [])
        )
        lines.append(" \\\n    ".join(quoted))
    for n in variant.decodings:
        cmd = eval_command(checkpoint, profile, n, f"{eval_dir}/{run_name(variant.name, n)}", eval_seed)
        lines.append(" \\\n    ".join(shlex.quote(arg) for arg in cmd))
    return [*lines, "```", ""]


def command_sheet(profile: Profile, out: str | None = None) -> str:
    """Markdown with the exact lerobot-train / lerobot-eval commands of every variant of a profile, in the
    runner's layout under `out` (default outputs/cmp_<profile>): data/, runs/<variant>/<stage>, evals/<run>.
    configs/pusht_<profile>.md is this followed by setting (c)'s (`setting_c.full_command_sheet`)."""
    out = out or f"outputs/cmp_{profile.name}"
    lines = [f"# `{profile.name}` profile: one flag set per variant", "",
             "Datasets as made by `examples/run_pusht_comparison.py` (see `harness/lerobot_contrastive_harness/experiments/datasets.py`); "
             "the good-only baseline reads the annotator's good-episode list. Every variant trains the EDM teacher, "
             "then distils it into the one-step student that is evaluated. The diffusion peer's `--steps` is "
             "computed by the runner from b_vanilla's measured training wall time (`variants.peer_steps`); "
             "STEPS stands for it here.", ""]  # fmt: skip
    for variant in all_variants("binary"):
        lines += variant_sheet(variant, profile, f"{out}/data", f"{out}/runs/{variant.name}", f"{out}/evals")
    return "\n".join(lines) + "\n"
