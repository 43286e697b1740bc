"""Students trained on segment labels against whole-demo labels: held-bias noise in one window per demo, K intact.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 .venv/bin/python benchmarks/segment_students.py            # the commands
    PYTHONPATH=$PWD OMP_NUM_THREADS=1 .venv/bin/python benchmarks/segment_students.py --run      # run them

Data (stock console scripts, dev role: data seed 1): the 206 real demos (`lerobot-contrastive-import`), K of them
intact and every other one corrupted with held-bias noise in one 30-step window (`lerobot-contrastive-corrupt
--keep_intact=K --kind=bias --window=30 --seed=1`), labelled twice by `lerobot-contrastive-annotate
--statistic=mixture` (`DEMO_LABEL_FLAGS`): whole-demo labels, and with `--segments=true`. Arms: one setting-(d)
recipe (`--recipe`; default `ambient_two_thirds_good`, the scarce regime's choice on dev: ambient use of the
bad-labelled frames, two thirds of each batch good-labelled frames, so the good frames that segments find in a bad
demo are drawn as good data; the cpu profile's EDM teacher of 1000 steps, then a one-step student of 1000 CTM
steps) on each labelled copy, per training seed; each student evaluated by stock lerobot-eval on the dev env seeds
(200000..200099), with N = 1 and, for a recipe with a contrast, its default N. About 14 min of CPU per training
stage on two cores. Resumable: a finished dataset, checkpoint or evaluation is kept; an unfinished training run
starts again. `--run` writes `benchmarks/results/segment_students.{json,md}` once every evaluation exists.
"""

import argparse
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.label_quality import ZARR  # noqa: E402
from lerobot_contrastive_harness.benchmarking.results import markdown_table, write_results  # noqa: E402
from lerobot_contrastive_harness.experiments.pooled import pooled_difference  # noqa: E402
from lerobot_contrastive_harness.experiments.protocol import ROLES, TUNABLE, Tuning  # noqa: E402
from lerobot_contrastive_harness.experiments.recipes import RECIPES, decodings, variant  # noqa: E402
from lerobot_contrastive_harness.experiments.results import episode_metrics, interval  # noqa: E402
from lerobot_contrastive_harness.experiments.variants import PROFILES, eval_command, run_name, train_command  # noqa: E402

ROLE = ROLES["dev"]
WINDOW = 30
# Demo labels of both arms: on this set the annotator's default statistic labels 3 of the 186 corrupted demos bad
# (their final scores spread down from the intact cluster with no gap), mixture 101 (benchmarks/segment_labels.md).
DEMO_LABEL_FLAGS = ("--statistic=mixture",)
LABELS = {"whole": DEMO_LABEL_FLAGS, "segments": (*DEMO_LABEL_FLAGS, "--segments=true")}
DEFAULT_TUNING = Tuning({k: v[0] for k, v in TUNABLE.items()}, {k: "default" for k in TUNABLE})


def data_steps(out: Path, k: int) -> list[tuple[Path, list[str]]]:
    """(dataset root, the command that makes it) of the source, the corrupted set and its two labelled copies."""
    clean, noisy = out / "data" / "clean", out / "data" / f"window_bias_k{k}"
    steps = [(clean, ["lerobot-contrastive-import", f"--zarr_path={ZARR}", "--repo_id=local/seg_clean",
                      f"--root={clean}"]),
             (noisy, ["lerobot-contrastive-corrupt", "--repo_id=local/seg_clean", f"--root={clean}",
                      f"--new_repo_id=local/{noisy.name}", f"--new_root={noisy}", f"--keep_intact={k}",
                      "--kind=bias", f"--window={WINDOW}", f"--seed={ROLE.data_seed}"])]  # fmt: skip
    for labels, flags in LABELS.items():
        root = noisy.with_name(f"{noisy.name}_{labels}")
        steps.append((root, ["lerobot-contrastive-annotate", f"--repo_id=local/{noisy.name}", f"--root={noisy}",
                             f"--new_repo_id=local/{root.name}", f"--new_root={root}", *flags]))  # fmt: skip
    return steps


def arm_steps(out: Path, recipe: str, k: int, seed: int) -> list[tuple[str, Path, list[str]]]:
    """(kind, what it makes, command) of each arm's teacher, student and evaluations."""
    profile, steps = PROFILES["cpu"], []
    for labels in LABELS:
        root = out / "data" / f"window_bias_k{k}_{labels}"
        arm = variant(recipe, run_base(recipe, labels, k, seed), "d", DEFAULT_TUNING, seed, root.name)
        run = out / "runs" / arm.name
        teacher = run / "teacher" / "checkpoints" / "last" / "pretrained_model"
        student = run / "distill" / "checkpoints" / "last" / "pretrained_model"
        for stage, made, path in (("teacher", teacher, None), ("distill", student, str(teacher))):
            cmd = train_command(arm, profile, f"local/{root.name}", str(root), str(run / stage), stage, None, path)
            steps.append(("train", made / "model.safetensors", cmd))
        for n in arm.decodings:
            ev = out / "evals" / run_name(arm.name, n)
            steps.append(("eval", ev / "eval_info.json", eval_command(str(student), profile, n, str(ev),
                                                                      ROLE.eval_seed)))  # fmt: skip
    return steps


def run_base(recipe: str, labels: str, k: int, seed: int) -> str:
    """The run name of `recipe` on the `labels` copy with `k` intact demos and training seed `seed`."""
    return f"seg_{recipe}_{labels}_k{k}_s{seed}"


def execute(cmd: list[str], made: Path, log: Path, output_dir: Path | None = None) -> None:
    """Runs `cmd` unless `made` exists (an unfinished `output_dir` is removed first); stderr+stdout to `log`."""
    if made.exists():
        return
    if output_dir is not None:
        shutil.rmtree(output_dir, ignore_errors=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    print(f"running {shlex.join(cmd[:2])} ... (log {log})", flush=True)
    local = Path(sys.executable).with_name(cmd[0])  # this environment's console script, else the one on PATH
    with log.open("w") as f:
        if subprocess.run([str(local) if local.exists() else cmd[0], *cmd[1:]], stdout=f,
                          stderr=subprocess.STDOUT).returncode != 0:  # fmt: skip
            raise SystemExit(f"failed: {shlex.join(cmd)} (see {log})")


def report(out: Path, recipe: str, k: int, seeds: list[int], results_dir: Path = REPO / "benchmarks" / "results"
           ) -> None:  # fmt: skip
    """Writes `results_dir/segment_students.{json,md}`: each student's avg_max_reward (pc_success), and per N
    segments - whole, paired by episode and training seed."""
    rows, payload, diffs, metrics = [], [], [], {}
    for n in decodings(recipe):
        for labels in LABELS:
            for seed in seeds:
                info = out / "evals" / run_name(run_base(recipe, labels, k, seed), n) / "eval_info.json"
                m = metrics.setdefault((labels, n), {})[seed] = episode_metrics(info, ROLE.eval_seed)
                payload.append({"labels": labels, "seed": seed, "N": n, "avg_max_reward": m["avg_max_reward"],
                                "pc_success": m["pc_success"]})  # fmt: skip
                rows.append([labels, seed, n, f"{m['avg_max_reward']:.3f}", f"{m['pc_success']:.1f}"])
        d = pooled_difference(metrics[("segments", n)], metrics[("whole", n)])
        keys = ("train_seeds", "diff", "ci95", "success_diff", "success_ci95", "per_seed_diff")
        diffs.append({"N": n, **{key: d[key] for key in keys}})
    table = markdown_table(["labels", "training seed", "N", "avg_max_reward", "pc_success"], rows)
    table += "\n" + markdown_table(
        ["N", "segments - whole, avg_max_reward [95 % CI]", "per training seed", "success, points [95 % CI]"],
        [[d["N"], interval(d["diff"], d["ci95"], signed=True),
          ", ".join(f"{seed}: {v:+.3f}" for seed, v in d["per_seed_diff"].items()),
          interval(d["success_diff"], d["success_ci95"], signed=True, digits=1)] for d in diffs])  # fmt: skip
    write_results(results_dir, "segment_students",
                  {"recipe": recipe, "k": k, "window": WINDOW, "rows": payload, "segments_minus_whole": diffs},
                  f"Students of `{recipe}` on segment labels against whole-demo labels (held-bias in a window, "
                  f"K = {k}, dev env seeds)", table)  # fmt: skip


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, default=10, help="intact demos of the 206")
    parser.add_argument("--recipe", default="ambient_two_thirds_good", choices=sorted(RECIPES),
                        help="the setting-(d) recipe both arms train")  # fmt: skip
    parser.add_argument("--seeds", type=int, nargs="+", default=[1000], help="training seeds")
    parser.add_argument("--out", type=Path, default=REPO / "outputs" / "segment_students")
    parser.add_argument("--run", action="store_true", help="run the commands (else print them)")
    args = parser.parse_args(argv)
    if not 0 < args.k < 206:
        raise SystemExit(f"--k={args.k}: the intact demos must be between 1 and 205")
    data = data_steps(args.out, args.k)
    arms = [s for seed in args.seeds for s in arm_steps(args.out, args.recipe, args.k, seed)]
    if not args.run:
        print("\n".join(shlex.join(cmd) for _, cmd in data))
        print("\n".join(shlex.join(cmd) for _, _, cmd in arms))
        return
    start = time.perf_counter()
    for root, cmd in data:
        execute(cmd, root, args.out / "logs" / f"data_{root.name}.log")
    for kind, made, cmd in arms:
        name = made.parent.name if kind == "eval" else f"{made.parents[4].name}_{made.parents[3].name}"
        execute(cmd, made, args.out / "logs" / f"{name}.log", made.parents[3] if kind == "train" else None)
    report(args.out, args.recipe, args.k, args.seeds)
    print(f"done in {time.perf_counter() - start:.0f} s: benchmarks/results/segment_students.md")


if __name__ == "__main__":
    main()
