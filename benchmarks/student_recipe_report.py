"""The table of `benchmarks/student_recipe.sh`: every student's avg_max_reward and pc_success beside its teacher's,
with paired differences over the same 50 episodes (env seeds 1000..1049).

    .venv/bin/python benchmarks/student_recipe_report.py [--runs outputs/student_recipe] [--out benchmarks/results]
"""

import argparse
from pathlib import Path

from lerobot_contrastive_harness.experiments import results

SEED = 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("outputs/student_recipe"))
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    parser.add_argument("--note", default="", help="a line on the machine and how the runs were made")
    args = parser.parse_args()
    teacher = results.episode_metrics(args.runs / "teacher" / "eval_N1" / "eval_info.json", SEED)
    rows = []
    for run in sorted(p for p in args.runs.iterdir() if (p / "flags.txt").exists()):
        for info in sorted(run.glob("eval_N*/eval_info.json")):
            m = results.episode_metrics(info, SEED)
            diff, ci = results.paired_difference(m["max_rewards"], teacher["max_rewards"])
            rows.append({"name": run.name, "flags": (run / "flags.txt").read_text().strip(),
                         "N": int(info.parent.name.removeprefix("eval_N")), **m,
                         "vs_teacher": diff, "vs_teacher_ci95": ci,
                         "ratio_to_teacher": m["avg_max_reward"] / teacher["avg_max_reward"]})  # fmt: skip
    lines = [
        "# One-step students from one teacher: the distillation recipe (Push-T, CPU)", "",
        "Commands: `bash examples/pusht_end_to_end.sh` (the teacher: binary labels, the 206 clean demos, 1000 steps), "
        "`bash benchmarks/student_recipe.sh NAME FLAGS...` per row (1000 CTM steps, batch 64, one thread), then "
        "`.venv/bin/python benchmarks/student_recipe_report.py`. 50 episodes, env seeds 1000..1049, one training "
        "seed: a pilot, not the grid. Difference = student - teacher, paired over the same episodes.", "",
        *([args.note, ""] if args.note else []),
        f"Teacher (4 Heun steps, 8 U-Net passes per chunk): avg_max_reward "
        f"{results.interval(teacher['avg_max_reward'], teacher['avg_max_reward_ci95'])}, "
        f"pc_success {teacher['pc_success']:.0f} %.", "",
        "| student | distill flags | N | avg_max_reward [95 % CI] | pc_success | vs teacher [95 % CI] | of teacher |",
        "|---|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows:
        lines.append(f"| {r['name']} | `{r['flags'] or '(defaults)'}` | {r['N']} | "
                     f"{results.interval(r['avg_max_reward'], r['avg_max_reward_ci95'])} | {r['pc_success']:.0f} % | "
                     f"{results.interval(r['vs_teacher'], r['vs_teacher_ci95'], signed=True)} | "
                     f"{100 * r['ratio_to_teacher']:.0f} % |")  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "student_recipe.md").write_text("\n".join(lines) + "\n")
    results.write_json(args.out / "student_recipe.json", {"teacher": teacher, "rows": rows})
    print("\n".join(lines))


if __name__ == "__main__":
    main()
