"""Where the one-step students stand against their teachers: the grid's teachers sampled with more Heun steps,
and students distilled again with other distill flags.

The grid (`examples/run_pusht_comparison.py --eval_teacher`) evaluates every teacher with the cpu profile's
4 Heun steps (8 U-Net passes per chunk). This evaluates the same teachers with `--heun_steps` (default 10, the
policy's default `teacher_inference_steps`) on the same env seeds. Each `--distill VARIANT=FLAGS` distils the
grid's teacher of VARIANT again with the grid's own distill command plus FLAGS, and evaluates the student with
N = 1. Every difference is paired over the same episodes. Run the grid first, then:

    .venv/bin/python benchmarks/student_gap.py --grid_dir=outputs/cmp_cpu --output_dir=outputs/student_gap \
        --distill "a_vanilla=--policy.ctm_teacher_steps=4" --distill "a_vanilla=--policy.ctm_teacher_steps=10"

Finished runs in --output_dir are reused. Writes benchmarks/results/student_gap.{json,md}.
"""

import argparse
import json
import os
import re
import shlex
import sys
from pathlib import Path

from lerobot_contrastive_harness.experiments.datasets import grid_dataset
from lerobot_contrastive_harness.experiments.results import episode_metrics, interval, paired_difference, write_json
from lerobot_contrastive_harness.experiments.runner import GridRunner, shell_line
from lerobot_contrastive_harness.experiments.variants import EVAL_SEED, PROFILES, all_variants, run_name
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig

RESULTS = Path(__file__).resolve().parent / "results"
POLICY_HEUN_STEPS = ContrastiveConsistencyConfig.teacher_inference_steps  # what a teacher samples with by default


def evaluated_variants(grid_dir: Path) -> list:
    """The grid's teacher -> student variants (setting (a)'s either mode) whose student has been evaluated with
    N = 1, in the grid's order."""
    by_name = {v.name: v for mode in ("binary", "continuous") for v in all_variants(mode) if not v.is_peer}
    return [v for v in by_name.values() if (grid_dir / "evals" / run_name(v.name, 1) / "eval_info.json").exists()]


def grid_metrics(grid_dir: Path, run: str) -> dict | None:
    """Per-episode metrics of one finished grid evaluation, None if it has not run."""
    info = grid_dir / "evals" / run / "eval_info.json"
    return episode_metrics(info, EVAL_SEED) if info.exists() else None


def vanilla_of(variant, variants: list) -> str | None:
    """The vanilla BC variant trained on the same demos as `variant` (None for vanilla itself or when absent)."""
    if variant.mode == "off" and not variant.good_only:
        return None
    same_data = [v for v in variants if v.mode == "off" and not v.good_only and (v.setting, v.data) ==
                 (variant.setting, variant.data)]  # fmt: skip
    return same_data[0].name if same_data else None


def slug(flags: str) -> str:
    """A folder name for a flag set: "--policy.ctm_teacher_steps=4" -> "ctm_teacher_steps=4"."""
    return re.sub(r"[^A-Za-z0-9.=_-]+", "_", flags.replace("--policy.", "")).strip("_")


def versus(a: dict, b: dict) -> dict:
    """a - b paired over the same episodes, and a / b, of avg_max_reward."""
    diff, ci = paired_difference(a["max_rewards"], b["max_rewards"])
    return {"diff": diff, "ci95": ci, "ratio": a["avg_max_reward"] / b["avg_max_reward"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--grid_dir", type=Path, default=Path("outputs/cmp_cpu"))
    parser.add_argument("--output_dir", type=Path, default=Path("outputs/student_gap"))
    parser.add_argument("--profile", choices=sorted(PROFILES), default="cpu")
    parser.add_argument(
        "--heun_steps", type=int, default=POLICY_HEUN_STEPS, help="Heun steps of the teachers' evaluation"
    )
    parser.add_argument("--variants", nargs="*", metavar="VARIANT", help="only these grid variants (default: all)")
    parser.add_argument("--distill", action="append", default=[], metavar="VARIANT=FLAGS",
                        help="distil VARIANT's teacher again with FLAGS added to the grid's distill command "
                        "(quoted; repeat for more)")  # fmt: skip
    parser.add_argument("--results_dir", type=Path, default=RESULTS)
    args = parser.parse_args()
    os.environ["HF_HUB_OFFLINE"] = "1"
    grid_dir = args.grid_dir.resolve()
    variants = [v for v in evaluated_variants(grid_dir) if not args.variants or v.name in args.variants]
    if not variants:
        parser.error(f"no evaluated grid variant in {args.grid_dir}: run examples/run_pusht_comparison.py first")
    by_name = {v.name: v for v in variants}
    students: dict[str, list[str]] = {}
    for item in args.distill:
        name, _, flags = item.partition("=")
        if name not in by_name:
            parser.error(
                f"--distill {item}: {name} is not an evaluated variant of {args.grid_dir} ({', '.join(by_name)})"
            )
        if by_name[name].good_only:
            parser.error(f"--distill {item}: good-only students need the episode list; distil a variant on all demos")
        if not flags.strip():
            parser.error(f"--distill {item}: no flags (without them it is the grid's own student)")
        students.setdefault(name, []).append(flags)

    profile = PROFILES[args.profile]
    runner = GridRunner(profile, args.output_dir)
    heun_flag = f"--policy.teacher_inference_steps={args.heun_steps}"
    rows = []
    for v in variants:
        info = json.loads((grid_dir / "runs" / v.name / "train.json").read_text())
        student = grid_metrics(grid_dir, run_name(v.name, 1))
        teacher = runner.evaluate_once(f"{v.name}_teacher_heun{args.heun_steps}", info["teacher_checkpoint"], 1,
                                       [heun_flag])  # fmt: skip
        row = {"variant": v.name, "label": v.label, "student": student, "teacher": teacher,
               "teacher_grid": grid_metrics(grid_dir, run_name(v.name, 1, teacher=True)),
               "student_vs_teacher": versus(student, teacher), "vanilla": vanilla_of(v, variants)}  # fmt: skip
        row["grid_distill_wall_s"] = info["stages"]["distill"]["wall_s"]
        row["new_students"] = {}
        data = grid_dataset(grid_dir / "data", v.dataset)
        for flags in students.get(v.name, []):
            name = f"{v.name}_{slug(flags)}"
            distilled = runner.train_once(
                name, v, profile, data, "distill", info["teacher_checkpoint"], shlex.split(flags)
            )
            again = runner.evaluate_once(f"{name}_N1", distilled["checkpoint"], 1)
            row["new_students"][flags] = {**again, "train_wall_s": distilled["wall_s"], "command": distilled["command"],
                                          "checkpoint": distilled["checkpoint"],
                                          "vs_student": versus(again, student), "vs_teacher": versus(again, teacher)}  # fmt: skip
        rows.append(row)
    write(rows, args, profile)


def write(rows: list[dict], args: argparse.Namespace, profile) -> None:
    k = args.heun_steps
    command = shell_line([".venv/bin/python", "benchmarks/student_gap.py", *sys.argv[1:]])
    episodes = rows[0]["student"]["n_episodes"]
    lines = [
        f"# One-step students against their teachers sampled with {k} Heun steps (Push-T, `{profile.name}` grid)", "",
        f"Command: `{command}`, on the grid's trained checkpoints. {episodes} episodes, env seeds {EVAL_SEED}.."
        f"{EVAL_SEED + episodes - 1} (the grid's); one training seed. The grid's teacher column is its "
        f"`--eval_teacher` row ({profile.policy.get('teacher_inference_steps', POLICY_HEUN_STEPS)} Heun steps); differences are "
        "paired over the same episodes.", "",
        f"| variant | one-step student, N = 1 | teacher, grid's Heun steps | teacher, {k} Heun steps | "
        f"student - teacher ({k} Heun) [95 % CI] | student / teacher ({k} Heun) |", "|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows:
        s, t, g, d = r["student"], r["teacher"], r["teacher_grid"], r["student_vs_teacher"]
        grid_teacher = interval(g["avg_max_reward"], g["avg_max_reward_ci95"]) if g else "-"
        lines.append(f"| {r['variant']}: {r['label']} | {interval(s['avg_max_reward'], s['avg_max_reward_ci95'])}, pc "
                     f"{s['pc_success']:.0f} % | {grid_teacher} | {interval(t['avg_max_reward'], t['avg_max_reward_ci95'])}"
                     f", pc {t['pc_success']:.0f} % | {interval(d['diff'], d['ci95'], signed=True)} | "
                     f"{100 * d['ratio']:.0f} % |")  # fmt: skip
    distilled = [(r, flags, n) for r in rows for flags, n in r["new_students"].items()]
    if distilled:
        lines += ["", "## Students distilled again: the grid's distill command plus the flags", "",
                  "Distill wall: lerobot-train's, under whatever ran beside it (the grid: two processes), so compare "
                  "the cost by U-Net passes: a distillation step makes 4 + 2 x ctm_teacher_steps passes at batch "
                  "64, 2 of them with gradients, one of those at twice the batch (DSM and the CTM jump).", "",
                  "| variant | added flags | student, N = 1 | vs the grid's student [95 % CI] | vs its teacher "
                  f"({k} Heun) [95 % CI] | of teacher | distill wall (grid's) |", "|---|---|---|---|---|---|---|"]  # fmt: skip
        for r, flags, n in distilled:
            lines.append(f"| {r['variant']} | `{flags}` | {interval(n['avg_max_reward'], n['avg_max_reward_ci95'])}, pc "
                         f"{n['pc_success']:.0f} % | {interval(n['vs_student']['diff'], n['vs_student']['ci95'], signed=True)}"
                         f" | {interval(n['vs_teacher']['diff'], n['vs_teacher']['ci95'], signed=True)} | "
                         f"{100 * n['vs_teacher']['ratio']:.0f} % | {n['train_wall_s'] / 60:.1f} min "
                         f"({r['grid_distill_wall_s'] / 60:.1f}) |")  # fmt: skip
    by_variant = {r["variant"]: r for r in rows}
    pairs = [(r, flags, n, by_variant[r["vanilla"]]) for r, flags, n in distilled
             if r["vanilla"] in by_variant and flags in by_variant[r["vanilla"]]["new_students"]]  # fmt: skip
    if pairs:
        lines += ["", "## Against vanilla BC on the same demos, both students distilled with the same flags", "",
                  "| variant - vanilla | added flags | new students [95 % CI] | the grid's students [95 % CI] |",
                  "|---|---|---|---|"]  # fmt: skip
        for r, flags, n, base in pairs:
            new, old = versus(n, base["new_students"][flags]), versus(r["student"], base["student"])
            lines.append(f"| {r['variant']} - {base['variant']} | `{flags}` | "
                         f"{interval(new['diff'], new['ci95'], signed=True)} | "
                         f"{interval(old['diff'], old['ci95'], signed=True)} |")  # fmt: skip
    args.results_dir.mkdir(parents=True, exist_ok=True)
    write_json(args.results_dir / "student_gap.json", {"command": command, "heun_steps": k, "rows": rows})
    (args.results_dir / "student_gap.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
