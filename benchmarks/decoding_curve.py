"""Contrastive decoding on the one-step student: success and cost against the number of candidates N.

Distils the comparison grid's setting-(b) binary teacher (mixed-quality demos, binary consensus labels) into a
one-step student with the default CTM target, through stock `lerobot-train`; evaluates it with stock
`lerobot-eval` on the grid's 100 env seeds for each N (N = 1 is plain sampling; N > 1 draws N chunks in one
batched pass, filters them by consensus and picks the best by the policy's default `decoding.score`: the
generator's f, which for the default student is the frozen teacher's); and times one chunk at batch 1 on CPU
(1 thread) for each N. Differences are paired against N = 1 over the same episodes.
Run the grid first (`examples/run_pusht_comparison.py --profile=cpu --output_dir=outputs/cmp_cpu`), then:

    .venv/bin/python benchmarks/decoding_curve.py --grid_dir=outputs/cmp_cpu --output_dir=outputs/decoding

Finished runs in --output_dir are reused. Writes benchmarks/results/decoding_curve.{json,md,png}.
"""

import argparse
import json
import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from lerobot_contrastive_harness.experiments.datasets import grid_dataset
from lerobot_contrastive_harness.experiments.results import (
    chunk_latency_ms,
    interval,
    paired_difference,
    reward_error_bars,
)
from lerobot_contrastive_harness.experiments.runner import GridRunner, shell_line
from lerobot_contrastive_harness.experiments.variants import EVAL_SEED, PROFILES, SETTING_B, distill_profile

RESULTS = Path(__file__).resolve().parent / "results"
CANDIDATES = (1, 2, 4, 8, 16)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--grid_dir", type=Path, default=Path("outputs/cmp_cpu"))
    parser.add_argument("--output_dir", type=Path, default=Path("outputs/decoding"))
    parser.add_argument("--profile", choices=sorted(PROFILES), default="cpu")
    parser.add_argument("--distill_steps", type=int, default=200)
    parser.add_argument("--candidates", type=int, nargs="+", default=list(CANDIDATES))
    parser.add_argument("--results_dir", type=Path, default=RESULTS)
    args = parser.parse_args()
    os.environ["HF_HUB_OFFLINE"] = "1"
    variant = next(v for v in SETTING_B if v.name == "b_binary")
    teacher = args.grid_dir.resolve() / "runs" / variant.name / "teacher" / "checkpoints" / "last" / "pretrained_model"
    data = grid_dataset(args.grid_dir.resolve() / "data", "mixed_annotated")
    if not (teacher / "model.safetensors").exists() or not data.root.exists():
        parser.error(f"no grid run in {args.grid_dir}: run examples/run_pusht_comparison.py first")

    profile = distill_profile(PROFILES[args.profile], args.distill_steps)
    runner = GridRunner(profile, args.output_dir)
    student = runner.train_once("b_binary_student", variant, profile, data, "distill", str(teacher))
    rows = []
    for n in args.candidates:
        metrics = runner.evaluate_once(f"student_N{n}", student["checkpoint"], n)
        rows.append({"N": n, **metrics, "chunk_ms": chunk_latency_ms(student["checkpoint"], n, repeats=50)})
    plain = rows[0]
    for row in rows:
        row["difference_vs_plain"], row["difference_ci95"] = paired_difference(row["max_rewards"], plain["max_rewards"])
        row["latency_ratio"] = row["chunk_ms"] / plain["chunk_ms"]
    payload = {"teacher": str(teacher), "student": student, "rows": rows}
    write(payload, profile, args.results_dir)


def write(payload: dict, profile, results_dir: Path) -> None:
    rows = payload["rows"]
    results_dir.mkdir(parents=True, exist_ok=True)
    (results_dir / "decoding_curve.json").write_text(json.dumps(payload, indent=2) + "\n")
    command = shell_line([".venv/bin/python", "benchmarks/decoding_curve.py", *sys.argv[1:]])
    lines = [
        "# Contrastive decoding on the one-step student: N candidates (setting (b), binary labels, CPU)", "",
        f"Command: `{command}`. Student: the grid's `b_binary` teacher distilled for {profile.distill_steps} steps "
        f"(default CTM target), U-Net {profile.policy['down_dims']}. avg_max_reward over the env seeds {EVAL_SEED}.."
        f"{EVAL_SEED + rows[0]['n_episodes'] - 1}; difference = N - N=1, paired over the same episodes; chunk = one "
        "`generate_chunk` at batch 1, 1 torch thread, median of 50.", "",
        "| N | avg_max_reward [95 % CI] | pc_success | difference vs N = 1 [95 % CI] | ms per chunk | x N = 1 |",
        "|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['N']} | {interval(r['avg_max_reward'], r['avg_max_reward_ci95'])} | {r['pc_success']:.0f} % | "
                     f"{interval(r['difference_vs_plain'], r['difference_ci95'], signed=True)} | {r['chunk_ms']:.1f} | "
                     f"{r['latency_ratio']:.2f} |")  # fmt: skip
    (results_dir / "decoding_curve.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    fig, (quality, cost) = plt.subplots(1, 2, figsize=(11, 4))
    counts = [r["N"] for r in rows]
    quality.errorbar(counts, [r["avg_max_reward"] for r in rows], yerr=reward_error_bars(rows), marker="o", capsize=3)
    quality.set_ylabel("avg_max_reward (95 % CI)")
    cost.plot(counts, [r["chunk_ms"] for r in rows], "o-")
    cost.set_ylabel("ms per chunk, batch 1, 1 thread")
    for ax, title in ((quality, "success"), (cost, "cost")):
        ax.set_xscale("log", base=2)
        ax.set_xticks(counts, [str(n) for n in counts])
        ax.set_xlabel("candidates N")
        ax.set_title(f"one-step student, {title} against N")
    fig.tight_layout()
    fig.savefig(results_dir / "decoding_curve.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
