"""The Push-T comparison grid (issue 5): training profiles, variants, and the lerobot-train / lerobot-eval flags.

Setting (b): the 206 human demos plus corrupted copies of a third of them; setting (a): the 206 clean demos.
Every variant of a profile trains with the same seed and the same number of optimizer steps (the budget is in
steps, not wall time, so results do not depend on the machine's load) and is evaluated on the same env seeds.
"""

from __future__ import annotations

import dataclasses
import shlex
from dataclasses import dataclass, field

TRAIN_SEED = 1000
# lerobot-eval seeds episode i of a run with `--seed` + i, so every evaluation sees the same initial states.
EVAL_SEED = 100_000
DECODING_N = 16


@dataclass(frozen=True)
class Profile:
    """A training / evaluation budget shared by all variants."""

    name: str
    teacher_steps: int
    # 0: evaluate the EDM teacher itself (Heun sampling); > 0: distil a one-step consistency student.
    distill_steps: int
    batch_size: int
    num_workers: int
    eval_episodes: int
    eval_batch_size: int
    device: str = "cpu"
    # --policy.* flags (network size, noise levels per sample, optimizer, schedule) applied to every variant.
    policy: dict[str, str] = field(default_factory=dict)
    log_freq: int = 100

    def steps(self, stage: str) -> int:
        return self.teacher_steps if stage == "teacher" else self.distill_steps

    def policy_flags(self) -> list[str]:
        return [f"--policy.{key}={value}" for key, value in self.policy.items()]


PROFILES = {
    # Plumbing only (CI): a few steps on a handful of episodes, 2 eval episodes.
    "micro": Profile(
        "micro", teacher_steps=4, distill_steps=2, batch_size=8, num_workers=0, eval_episodes=2,
        eval_batch_size=2, log_freq=1,
        policy={"down_dims": "[16,32]", "diffusion_step_embed_dim": "16", "noise_samples_per_item": "1",
                "teacher_inference_steps": "2", "scheduler_warmup_steps": "1",
                "contrastive.critic_hidden_dims": "[32]"},
    ),
    # 2-core CPU (configs/README.md has the measurements): a light U-Net, 4 noise levels per loaded sample, the
    # EDM teacher evaluated directly with 4 Heun steps. Chosen when a 200-step CTM distillation with the one-bin
    # target scored 0.16 (teacher 0.74); the default CTM target now distils well (benchmarks/distillation.py),
    # but the committed comparison results were made with this profile as it is.
    "cpu": Profile(
        "cpu", teacher_steps=600, distill_steps=0, batch_size=64, num_workers=1, eval_episodes=100,
        eval_batch_size=50,
        policy={"down_dims": "[32,64,128]", "noise_samples_per_item": "4", "optimizer_lr": "1e-3",
                "scheduler_warmup_steps": "100", "teacher_inference_steps": "4"},
    ),
    # Paper scale: Diffusion Policy's Push-T U-Net, 500 epochs of the setting-(b) dataset at batch 256
    # (~34.2k frames -> 134 steps/epoch), then a consistency distillation of 100 epochs.
    "gpu": Profile(
        "gpu", teacher_steps=67_000, distill_steps=13_400, batch_size=256, num_workers=8, eval_episodes=100,
        eval_batch_size=50, device="cuda", log_freq=500,
        policy={"down_dims": "[256,512,1024]", "diffusion_step_embed_dim": "128", "noise_samples_per_item": "1",
                "optimizer_lr": "1e-4", "scheduler_warmup_steps": "500", "ema_decay": "0.9999",
                "teacher_inference_steps": "10"},
    ),
}  # fmt: skip


def distill_profile(profile: Profile, steps: int) -> Profile:
    """`profile` with a `steps`-step distillation: one noise level per sample (the student learns from the
    teacher's ODE, not from more data) and a short warm-up. The measured CPU recipe of benchmarks/distillation.py."""
    policy = {**profile.policy, "noise_samples_per_item": "1", "scheduler_warmup_steps": "20"}
    return dataclasses.replace(profile, distill_steps=steps, policy=policy)


@dataclass(frozen=True)
class Variant:
    """One trained policy; `decodings` are the N values it is evaluated with (decoding needs no retraining)."""

    name: str
    setting: str  # "a" (clean demos) or "b" (demos + corrupted copies)
    label: str
    mode: str = "off"
    good_only: bool = False
    decodings: tuple[int, ...] = (1,)

    @property
    def dataset(self) -> str:
        """Key of the dataset it trains on (see `datasets.prepare_datasets`)."""
        if self.setting == "a":
            return "clean_annotated" if self.mode != "off" else "clean"
        return "mixed_annotated"


SETTING_B = (
    Variant("b_vanilla", "b", "vanilla BC (all demos)"),
    Variant("b_good_only", "b", "BC on consensus-good demos", good_only=True),
    Variant("b_binary", "b", "contrastive, binary labels", mode="binary", decodings=(1, DECODING_N)),
    Variant("b_continuous", "b", "contrastive, continuous scores", mode="continuous", decodings=(1, DECODING_N)),
)


def setting_a(best_mode: str) -> tuple[Variant, ...]:
    """Setting (a): vanilla and the best contrastive mode of setting (b)."""
    return (
        Variant("a_vanilla", "a", "vanilla BC (clean demos)"),
        Variant(f"a_{best_mode}", "a", f"contrastive, {best_mode}", mode=best_mode, decodings=(1, DECODING_N)),
    )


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
    """The stock `lerobot-train` command line of one stage ("teacher" or "distill") of a variant."""
    cmd = [
        "lerobot-train", "--policy.type=contrastive_consistency", f"--dataset.repo_id={repo_id}",
        f"--dataset.root={root}", f"--policy.device={profile.device}", "--policy.push_to_hub=false",
        f"--output_dir={output_dir}", f"--steps={profile.steps(stage)}",
        f"--batch_size={profile.batch_size}", f"--num_workers={profile.num_workers}", "--wandb.enable=false",
        f"--seed={TRAIN_SEED}", f"--log_freq={profile.log_freq}", "--save_freq=1000000000",
        f"--policy.stage={stage}", *profile.policy_flags(),
    ]  # fmt: skip
    if variant.mode != "off":  # off is the default (and a bare `off` is YAML's false to draccus)
        cmd.append(f"--policy.contrastive.mode={variant.mode}")
    if teacher_path:
        cmd.append(f"--policy.teacher_path={teacher_path}")
    if episodes is not None:
        cmd.append(f"--dataset.episodes=[{','.join(map(str, episodes))}]")
    return cmd


def eval_command(checkpoint: str, profile: Profile, num_candidates: int, output_dir: str) -> list[str]:
    """The stock `lerobot-eval` command line: gym-pusht, state observations, fixed env seeds."""
    return [
        "lerobot-eval", f"--policy.path={checkpoint}", "--env.type=pusht",
        "--env.obs_type=environment_state_agent_pos", f"--eval.n_episodes={profile.eval_episodes}",
        f"--eval.batch_size={profile.eval_batch_size}",
        f"--policy.device={profile.device}", f"--seed={EVAL_SEED}", f"--output_dir={output_dir}",
        f"--policy.decoding.num_candidates={num_candidates}",
    ]  # fmt: skip


def command_sheet(profile: Profile, data_dir: str = "outputs/pusht_comparison/data", out: str = "outputs/runs") -> str:
    """Markdown with the exact lerobot-train / lerobot-eval commands of every variant of a profile."""
    good = (
        "$(python -c \"import json;print(json.load(open('"
        + data_dir
        + "/mixed_annotated/meta/quality/good_episodes.json')))\" | tr -d ' ')"
    )
    lines = [f"# `{profile.name}` profile: one flag set per baseline", "",
             "Datasets as made by `examples/run_pusht_comparison.py` (see `lerobot_contrastive/experiments/datasets.py`); "
             "the good-only baseline reads the annotator's good-episode list.", ""]  # fmt: skip
    for variant in (*SETTING_B, *setting_a("binary")):
        name = variant.dataset
        run_dir = f"{out}/{variant.name}"
        stages = [("teacher", None)] + ([("distill", f"{run_dir}/teacher/checkpoints/last/pretrained_model")]
                                        if profile.distill_steps else [])  # fmt: skip
        lines += [f"## {variant.name}: {variant.label}", "", "```bash"]
        for stage, teacher in stages:
            cmd = train_command(variant, profile, f"local/cmp_{name}", f"{data_dir}/{name}", f"{run_dir}/{stage}",
                                stage, None, teacher)  # fmt: skip
            cmd = [shlex.quote(arg) for arg in cmd] + ([f"--dataset.episodes={good}"] if variant.good_only else [])
            lines.append(" \\\n    ".join(cmd))
        checkpoint = f"{run_dir}/{stages[-1][0]}/checkpoints/last/pretrained_model"
        for n in variant.decodings:
            cmd = eval_command(checkpoint, profile, n, f"{out}/eval_{variant.name}_N{n}")
            lines.append(" \\\n    ".join(shlex.quote(arg) for arg in cmd))
        lines += ["```", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    import sys

    print(command_sheet(PROFILES[sys.argv[1]]))
