"""The main job's budget split, recipe and decoding, chosen on dev env seeds.

Each split `TEACHERxDISTILL` (steps), optionally followed by extra lerobot-train flags of a stage
(`1000x1140,distill:--policy.ctm_teacher_steps=1`; `teacher:` for the teacher's), trains one teacher (training seed
1000, as the main job; shared by every split with the same teacher steps and flags) and one student per distillation
seed, all through `examples/pusht_end_to_end.sh` (the main job's own commands) on the main job's annotated demos.
Each student is evaluated with each decoding `N:n_action_steps` on 50 episodes of the dev env seeds
200000..200049, never the main job's 1000..1049. Runs one at a time, seed by seed (a stopped sweep leaves every
config at the same seeds, paired), and resumes: finished trainings and evaluations are kept. Writes
`<name>.{json,md}` (default `main_job_dev`): every run, and per config the mean over the seeds and the difference
against the first config (the main job before the choice), pooled over the seeds and paired by episode.

    bash scripts/main.sh   # once: the annotated demos under outputs/pusht_end_to_end/data
    .venv/bin/python benchmarks/main_job_dev.py --name main_job_dev_decoding --decodings 4:8 4:4 1:8 1:4 1:2
    .venv/bin/python benchmarks/main_job_dev.py --name main_job_dev_split --decodings 1:4 \\
        --splits 1000x1000 1400x600 600x1400
"""

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_contrastive_harness.benchmarking.main_job import parse_split, runs_by_config
from lerobot_contrastive_harness.benchmarking.render import main_job_dev
from lerobot_contrastive_harness.benchmarking.results import write_results
from lerobot_contrastive_harness.experiments import results

REPO = Path(__file__).resolve().parents[1]
DEV_SEED = 200_000


def folder(name: str) -> str:
    """`name` as one folder name (a flag's "/" and other odd characters become "_")."""
    return re.sub(r"[^\w.,:=+-]", "_", name)


def run_dir(out: Path, split: str, seed: int) -> Path:
    return out / folder(split) / f"s{seed}"


def teacher_dir(out: Path, split: str, seed: int) -> Path:
    """The teacher of `split`, trained at `seed`: one per teacher steps and flags."""
    teacher_steps, _, teacher_flags, _ = parse_split(split)
    return out / "teachers" / folder(",".join([f"{teacher_steps}_s{seed}", *teacher_flags]))


def eval_dir(out: Path, split: str, seed: int, decoding: str) -> Path:
    n, action_steps = decoding.split(":")
    return run_dir(out, split, seed) / f"eval_N{n}_na{action_steps}"


def evaluate(out: Path, data: Path, split: str, seeds: list[int], seed: int, decoding: str, episodes: int) -> None:
    """One run of the main job's script: trains what is missing (the teacher at the first seed), then evaluates the
    student with `decoding` on the dev env seeds."""
    teacher_steps, distill_steps, teacher_flags, distill_flags = parse_split(split)
    n, action_steps = decoding.split(":")
    env = os.environ | {
        "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}", "OUT": str(run_dir(out, split, seed)),
        "DATA": str(data), "TEACHER": str(teacher_dir(out, split, seeds[0])), "TEACHER_SEED": str(seeds[0]),
        "SEED": str(seed), "TEACHER_STEPS": teacher_steps, "DISTILL_STEPS": distill_steps,
        "TEACHER_FLAGS": " ".join(teacher_flags), "DISTILL_FLAGS": " ".join(distill_flags), "CANDIDATES": n,
        "ACTION_STEPS": action_steps,
        "EVAL_SEED": str(DEV_SEED), "EVAL_EPISODES": str(episodes), "EVAL": str(eval_dir(out, split, seed, decoding)),
    }  # fmt: skip
    log = run_dir(out, split, seed) / f"{Path(env['EVAL']).name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as f:
        subprocess.run(["bash", str(REPO / "examples" / "pusht_end_to_end.sh")], env=env, stdout=f,
                       stderr=subprocess.STDOUT, check=True)  # fmt: skip


def summarise(out: Path, splits: list[str], seeds: list[int], decodings: list[str], choose: bool = True) -> dict:
    """Every finished run, and per (split, decoding) config its mean over seeds and its pooled paired difference
    against the first config on the seeds both have; `choose`: name the best complete config as chosen (a check on
    other data, e.g. mixed demos, chooses nothing)."""
    runs = []
    for split in splits:
        for decoding in decodings:
            for seed in seeds:
                info = eval_dir(out, split, seed, decoding) / "eval_info.json"
                if info.exists():
                    runs.append({"split": split, "decoding": decoding, "seed": seed,
                                 **results.episode_metrics(info, DEV_SEED)})  # fmt: skip
    by_config = runs_by_config(runs)
    reference = (splits[0], decodings[0])
    configs = []
    for (split, decoding), by_seed in by_config.items():
        row = {"split": split, "decoding": decoding, "seeds": sorted(by_seed),
               "avg_max_reward": float(np.mean([r["avg_max_reward"] for r in by_seed.values()])),
               "pc_success": float(np.mean([r["pc_success"] for r in by_seed.values()]))}  # fmt: skip
        common = [s for s in sorted(by_seed) if s in by_config.get(reference, {})]
        if (split, decoding) != reference and common:
            diff, ci = results.paired_difference(
                np.concatenate([by_seed[s]["max_rewards"] for s in common]),
                np.concatenate([by_config[reference][s]["max_rewards"] for s in common]),
            )
            row |= {"vs_reference": diff, "vs_reference_ci95": ci, "paired_seeds": common}
        configs.append(row)
    complete = [c for c in configs if c["seeds"] == sorted(seeds)]
    best = max(complete, key=lambda c: c["avg_max_reward"], default=None)
    return {"dev_env_seeds": [DEV_SEED, DEV_SEED + (runs[0]["n_episodes"] - 1 if runs else 0)],
            "reference": {"split": reference[0], "decoding": reference[1]}, "runs": runs, "configs": configs,
            "chosen": {"split": best["split"], "decoding": best["decoding"]} if best and choose else None,
            "partial": len(runs) < len(splits) * len(seeds) * len(decodings)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--splits", nargs="+", default=["1000x1000"],
                        help="TEACHERxDISTILL steps[,teacher:FLAG][,distill:FLAG]...")  # fmt: skip
    parser.add_argument("--seeds", nargs="+", type=int, default=[1000, 1001, 1002], help="distillation seeds")
    parser.add_argument("--decodings", nargs="+", default=["4:8", "1:4"], help="N:n_action_steps")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--data", type=Path, default=Path("outputs/pusht_end_to_end/data"))
    parser.add_argument("--output_dir", type=Path, default=Path("outputs/main_job_dev"))
    parser.add_argument("--results_dir", type=Path, default=REPO / "benchmarks" / "results")
    parser.add_argument("--name", default="main_job_dev", help="the result files' name")
    parser.add_argument("--report_only", action="store_true", help="render the finished evaluations; run nothing")
    parser.add_argument("--note", default="", help="a line on the machine and how the runs were made")
    parser.add_argument("--check", action="store_true",
                        help="report the configs and choose none (a check on other data, --data, or a study whose "
                             "best config breaks a constraint such as the main job's wall time)")  # fmt: skip
    args = parser.parse_args()
    for split in args.splits:
        try:
            parse_split(split)
        except ValueError as e:
            parser.error(str(e))
    for decoding in args.decodings:
        if not re.fullmatch(r"\d+:\d+", decoding):
            parser.error(f"{decoding!r}: a decoding is N:n_action_steps, in integers")
    todo = [] if args.report_only else [
        (split, seed, decoding) for seed in args.seeds for split in args.splits for decoding in args.decodings
        if not (eval_dir(args.output_dir, split, seed, decoding) / "eval_info.json").exists()
    ]  # fmt: skip
    if todo and not (args.data / "pusht_annotated").exists():
        parser.error(f"no annotated demos at {args.data}/pusht_annotated: run `bash scripts/main.sh` first")
    for split, seed, decoding in tqdm(todo, desc="main job dev runs"):
        evaluate(args.output_dir, args.data.resolve(), split, args.seeds, seed, decoding, args.episodes)
    payload = summarise(args.output_dir, args.splits, args.seeds, args.decodings, choose=not args.check)
    title = "The main job's split and decoding on dev env seeds (Push-T, CPU)" + (
        " (PARTIAL)" if payload["partial"] else ""
    )
    write_results(args.results_dir, args.name, payload, title, main_job_dev(payload), args.note)
    print(main_job_dev(payload))


if __name__ == "__main__":
    main()
