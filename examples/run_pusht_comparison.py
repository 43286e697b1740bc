"""The Push-T comparison in one command: datasets, training, evaluation, tables and chart.

    python examples/run_pusht_comparison.py --profile=cpu --output_dir=outputs/cmp_cpu --results_dir=benchmarks/results

Every variant (setting (b): vanilla, good-only, contrastive binary / continuous; LeRobot's `diffusion` on
b_vanilla's data for b_vanilla's wall clock; setting (a): vanilla and the best contrastive mode of (b); then the
ablations: separate critic, old label defaults, held-bias corruption) trains an EDM teacher and distils it into
the one-step student with stock lerobot-train; stock lerobot-eval evaluates the students with N = 1 and the
default N on the same env seeds. Two chains of commands run at a time (--workers), one thread each.
results.json and comparison.{json,md,png} (output folder and --results_dir) are rewritten after every
evaluation, marked partial until the grid is complete. Rerunning the command resumes: finished datasets,
stages and evaluations are kept.
"""

import argparse
import os
from pathlib import Path

from lerobot_contrastive.experiments import results
from lerobot_contrastive.experiments.runner import GridRunner
from lerobot_contrastive.experiments.variants import EVAL_SEED, PROFILES

DEFAULT_ZARR = Path(__file__).resolve().parents[1].parent / "shared/data/pusht/pusht_cchi_v7_replay.zarr"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", choices=sorted(PROFILES), default="cpu")
    parser.add_argument("--output_dir", type=Path, default=Path("outputs/pusht_comparison"))
    parser.add_argument("--zarr_path", type=Path, default=DEFAULT_ZARR, help="the 206 real Push-T demos")
    parser.add_argument("--simulate", type=int, nargs=2, metavar=("EPISODES", "STEPS"),
                        help="use scripted gym-pusht episodes instead of the zarr (tests, no shared data)")  # fmt: skip
    parser.add_argument("--best_mode", choices=["binary", "continuous"],
                        help="contrastive mode of setting (a); default: the best of setting (b)")  # fmt: skip
    parser.add_argument("--only", nargs="+", metavar="VARIANT",
                        help="run only these variants, e.g. b_vanilla b_diffusion b_binary_critic")  # fmt: skip
    parser.add_argument("--eval_seed", type=int, default=EVAL_SEED,
                        help=f"first env seed of every evaluation (default {EVAL_SEED}); another value re-checks "
                        "the trained policies on other seeds, reported as comparison_seed<k>.*")  # fmt: skip
    parser.add_argument("--eval_teacher", action="store_true",
                        help="also evaluate every teacher (N = 1), for student vs teacher")  # fmt: skip
    parser.add_argument("--workers", type=int, default=2, help="command chains run at a time (2 on 2 cores)")
    parser.add_argument("--results_dir", type=Path, help="also write comparison.{json,md,png} here")
    parser.add_argument("--report_only", action="store_true",
                        help="rewrite the tables and chart from the finished evaluations (teachers' included when "
                        "evaluated); train nothing")  # fmt: skip
    args = parser.parse_args()
    if not args.simulate and not args.report_only and not args.zarr_path.exists():
        parser.error(f"no demos at {args.zarr_path}: pass --zarr_path or --simulate")

    os.environ["HF_HUB_OFFLINE"] = "1"
    runner = GridRunner(
        PROFILES[args.profile],
        args.output_dir,
        zarr_path=None if args.simulate else args.zarr_path,
        simulate=tuple(args.simulate) if args.simulate else None,
        eval_seed=args.eval_seed,
        report_dirs=(args.results_dir,) if args.results_dir else (),
        workers=args.workers,
        eval_teacher=args.eval_teacher,
    )
    if args.report_only:
        # The tables of the grid on disk: with its teachers' rows where it evaluated them, flag or not.
        runner.eval_teacher = args.eval_teacher or runner.has_teacher_evals()
        summary = runner.report()
        if summary["random_floor"] is None:
            parser.error(f"no finished grid in {args.output_dir}: nothing to report")
    else:
        summary = runner.run_grid(args.best_mode, set(args.only) if args.only else None)
    print(results.markdown(summary))


if __name__ == "__main__":
    main()
