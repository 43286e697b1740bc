"""Which CTM target makes a good one-step student on a CPU budget? One teacher, several distillations.

Imports the 206 Push-T demos, trains one EDM teacher with the comparison's `cpu` profile (setting (a), vanilla),
then distils it into one-step students with each CTM target below, all through stock `lerobot-train` with the
same seed, data and step budget, and evaluates the teacher (1 and 4 Heun steps) and every student (1 step) with
stock `lerobot-eval` on the comparison's 100 env seeds:

- `ctm_jump=neighbour, ctm_teacher_steps=1`: u is the grid bin after t (one Heun step; Consistency Policy);
- `ctm_jump=uniform, ctm_teacher_steps=k`: u is uniform in [s, t) on the grid and the teacher ODE is solved
  t -> u with k Heun steps (the CTM paper's sampling), so the target is mostly the teacher's own solution.

Run: ``.venv/bin/python benchmarks/distillation.py`` (``--distill_steps``, ``--output_dir``; finished runs in
--output_dir are reused). Writes benchmarks/results/distillation.{json,md,png}.
"""

import argparse
import json
import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from lerobot_contrastive_harness.experiments.datasets import DatasetRef
from lerobot_contrastive_harness.experiments.results import interval, paired_difference, reward_error_bars
from lerobot_contrastive_harness.experiments.runner import GridRunner, shell_line
from lerobot_contrastive_harness.experiments.variants import EVAL_SEED, PROFILES, Variant, distill_profile

ZARR = Path(__file__).resolve().parents[2] / "shared" / "data" / "pusht" / "pusht_cchi_v7_replay.zarr"
RESULTS = Path(__file__).resolve().parent / "results"
VANILLA = Variant("vanilla", "a", "vanilla BC (clean demos)")
# (ctm_jump, ctm_teacher_steps) of each student by default; the first is the baseline of the paired differences.
TARGETS = (("neighbour", 1), ("uniform", 1), ("uniform", 2), ("uniform", 4))
TEACHER_HEUN_STEPS = (1, 4)


def student_name(jump: str, steps: int) -> str:
    return f"student_{jump}_{steps}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--zarr_path", type=Path, default=ZARR)
    parser.add_argument("--output_dir", type=Path, default=Path("outputs/distillation"))
    parser.add_argument("--distill_steps", type=int, default=200)
    parser.add_argument("--profile", choices=sorted(PROFILES), default="cpu", help="teacher budget and network")
    parser.add_argument("--targets", nargs="+", default=[f"{j}:{k}" for j, k in TARGETS],
                        help="CTM targets as ctm_jump:ctm_teacher_steps; the first is the paired baseline")  # fmt: skip
    parser.add_argument("--results_dir", type=Path, default=RESULTS)
    args = parser.parse_args()
    if not args.zarr_path.exists():
        parser.error(f"Push-T demonstrations not found at {args.zarr_path} (--zarr_path)")
    os.environ["HF_HUB_OFFLINE"] = "1"
    teacher_profile = PROFILES[args.profile]
    profile = distill_profile(teacher_profile, args.distill_steps)
    runner = GridRunner(profile, args.output_dir)
    data = DatasetRef("local/distill_pusht", runner.out / "data" / "pusht")
    if not data.root.exists():
        runner.run(["lerobot-contrastive-import", f"--zarr_path={args.zarr_path}", f"--repo_id={data.repo_id}",
                    f"--root={data.root}"], "import")  # fmt: skip

    teacher = runner.train_once("teacher", VANILLA, teacher_profile, data, "teacher")
    rows = []
    for k in TEACHER_HEUN_STEPS:
        metrics = runner.evaluate_once(f"teacher_heun{k}", teacher["checkpoint"], 1,
                                       [f"--policy.teacher_inference_steps={k}"])  # fmt: skip
        rows.append({"name": f"teacher, {k} Heun steps", "network_passes": 2 * k, **metrics,
                     "train_wall_s": teacher["wall_s"]})  # fmt: skip
    targets = [(jump, int(steps)) for jump, steps in (t.split(":") for t in args.targets)]
    for jump, steps in targets:
        name = student_name(jump, steps)
        flags = [f"--policy.ctm_jump={jump}", f"--policy.ctm_teacher_steps={steps}"]
        student = runner.train_once(name, VANILLA, profile, data, "distill", teacher["checkpoint"], flags)
        rows.append({"name": name, "ctm_jump": jump, "ctm_teacher_steps": steps, "network_passes": 1,
                     **runner.evaluate_once(name, student["checkpoint"], 1), "train_wall_s": student["wall_s"],
                     "final_losses": student["final_losses"], "train_command": student["command"]})  # fmt: skip
    baseline = next(r for r in rows if r["name"] == student_name(*targets[0]))
    for row in rows:
        row["difference_vs_baseline"], row["difference_ci95"] = paired_difference(
            row["max_rewards"], baseline["max_rewards"]
        )
    write(rows, baseline["name"], teacher_profile, profile, teacher, args.results_dir)


def write(rows: list[dict], baseline_name: str, teacher_profile, profile, teacher: dict, results_dir: Path) -> None:
    results_dir.mkdir(parents=True, exist_ok=True)
    payload = {"profile": teacher_profile.name, "baseline": baseline_name, "distill_steps": profile.distill_steps,
               "teacher_steps": teacher_profile.teacher_steps, "teacher_command": teacher["command"],
               "rows": rows}  # fmt: skip
    (results_dir / "distillation.json").write_text(json.dumps(payload, indent=2) + "\n")
    lines = [
        "# One-step students from one EDM teacher: CTM targets (Push-T, CPU)", "",
        f"Command: `{shell_line(['.venv/bin/python', 'benchmarks/distillation.py', *sys.argv[1:]])}`. Teacher: the "
        f"comparison's `{teacher_profile.name}` profile ({teacher_profile.teacher_steps} steps, U-Net "
        f"{teacher_profile.policy['down_dims']}, the 206 clean demos, vanilla). Students: "
        f"{profile.distill_steps} distill steps each, same seed and data, batch {profile.batch_size}. avg_max_reward "
        f"over the env seeds {EVAL_SEED}..{EVAL_SEED + rows[0]['n_episodes'] - 1}; difference = row - "
        f"{baseline_name}, paired over the same episodes.", "",
        "| policy | U-Net passes per chunk | avg_max_reward [95 % CI] | pc_success | difference vs baseline [95 % CI] "
        "| train wall s |", "|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['name']} | {r['network_passes']} | {interval(r['avg_max_reward'], r['avg_max_reward_ci95'])} | "
                     f"{r['pc_success']:.0f} % | {interval(r['difference_vs_baseline'], r['difference_ci95'], signed=True)} | "
                     f"{r['train_wall_s']:.0f} |")  # fmt: skip
    (results_dir / "distillation.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    fig, ax = plt.subplots(figsize=(8, 4))
    names = [r["name"] for r in rows]
    colors = ["tab:gray" if n.startswith("teacher") else "tab:blue" for n in names]
    ax.barh(names, [r["avg_max_reward"] for r in rows], xerr=reward_error_bars(rows), color=colors, capsize=3)
    ax.invert_yaxis()
    ax.set_xlabel("avg_max_reward (95 % CI), 100 gym-pusht episodes")
    ax.set_title(f"one-step students after {profile.distill_steps} CTM steps vs their teacher")
    fig.tight_layout()
    fig.savefig(results_dir / "distillation.png", dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
