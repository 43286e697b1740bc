"""Which way should the generator learn from quality labels? Label conditioning vs a quality-weighted loss.

Trains the comparison grid's `b_binary` variant again (same data, seed, steps and flags) with the
generator's label conditioning off and its denoising loss weighted by quality instead, evaluates it on the
grid's env seeds, and reports paired differences against the grid's `b_binary` (label-conditioned) results.
Run the grid first (`examples/run_pusht_comparison.py --profile=cpu --output_dir=outputs/cmp_cpu`):

    .venv/bin/python benchmarks/generator_signal.py --grid_dir=outputs/cmp_cpu --output_dir=outputs/weighting

Finished training / evaluations in --output_dir are reused. Writes benchmarks/results/generator_signal.{json,md}.
"""

import argparse
import json
import os
import subprocess
from pathlib import Path

from lerobot_contrastive_harness.experiments.results import episode_metrics, paired_difference
from lerobot_contrastive_harness.experiments.variants import EVAL_SEED, PROFILES, SETTING_B, eval_command, train_command

WEIGHTED_FLAGS = ["--policy.contrastive.label_conditioning=false", "--policy.contrastive.quality_weighted_loss=true"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--grid_dir", type=Path, default=Path("outputs/cmp_cpu"))
    parser.add_argument("--output_dir", type=Path, default=Path("outputs/weighting"))
    parser.add_argument("--results_dir", type=Path, default=Path("benchmarks/results"))
    args = parser.parse_args()
    os.environ.update(HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")

    profile = PROFILES["cpu"]
    variant = next(v for v in SETTING_B if v.name == "b_binary")
    data = args.grid_dir / "data" / "mixed_annotated"
    teacher = args.output_dir / "b_binary_weighted" / "teacher"
    checkpoint = teacher / "checkpoints" / "last" / "pretrained_model"
    if not (checkpoint / "model.safetensors").exists():
        cmd = train_command(variant, profile, "local/cmp_mixed_annotated", str(data), str(teacher), "teacher")
        subprocess.run(cmd + WEIGHTED_FLAGS, check=True)

    rows = []
    for n in variant.decodings:
        out = args.output_dir / f"eval_N{n}"
        if not (out / "eval_info.json").exists():
            subprocess.run(eval_command(str(checkpoint), profile, n, str(out)), check=True)
        weighted = episode_metrics(out / "eval_info.json", EVAL_SEED)
        conditioned = episode_metrics(args.grid_dir / "evals" / f"b_binary_N{n}" / "eval_info.json", EVAL_SEED)
        diff, ci = paired_difference(conditioned["max_rewards"], weighted["max_rewards"])
        rows.append({"N": n, "label_conditioning": conditioned["avg_max_reward"],
                     "label_conditioning_ci95": conditioned["avg_max_reward_ci95"],
                     "quality_weighted": weighted["avg_max_reward"], "quality_weighted_ci95": weighted["avg_max_reward_ci95"],
                     "difference": diff, "difference_ci95": ci, "episodes": weighted["n_episodes"]})  # fmt: skip

    args.results_dir.mkdir(parents=True, exist_ok=True)
    (args.results_dir / "generator_signal.json").write_text(json.dumps(rows, indent=2))
    lines = ["# Generator: label conditioning vs quality-weighted loss (setting (b), binary labels, cpu profile)", "",
             "Command: `.venv/bin/python benchmarks/generator_signal.py`. avg_max_reward over the grid's 100 env seeds "
             f"{EVAL_SEED}..{EVAL_SEED + 99}; difference = conditioning - weighting, paired over the same episodes.", "",
             "| N | label conditioning | quality-weighted loss | difference [95 % CI] |", "|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['N']} | {r['label_conditioning']:.3f} | {r['quality_weighted']:.3f} | "
                     f"{r['difference']:+.3f} [{r['difference_ci95'][0]:+.3f}, {r['difference_ci95'][1]:+.3f}] |")  # fmt: skip
    (args.results_dir / "generator_signal.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
