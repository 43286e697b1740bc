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

Setting (c), the paper's (`--setting c`, harness/lerobot_contrastive_harness/experiments/setting_c.py): the demos corrupted in
place, in a folder per role (`--role dev|test`, harness/lerobot_contrastive_harness/experiments/protocol.py). Dev sweeps choose the
tuned values into <output_dir>/dev/tuning.json, which a test run reads (it accepts no tuned value on the command
line); reports: <output_dir>/<role>/setting_c.{json,md} (and setting_c_<role>.* in --results_dir).

    python examples/run_pusht_comparison.py --setting c --role dev --sweep ambient_sigma_min 0.1 0.2 0.5 1.0
    python examples/run_pusht_comparison.py --setting c --role test --train_seeds 1000 1001 1002 --only headline

Setting (d), scarce good demos (`--setting d`, harness/lerobot_contrastive_harness/experiments/setting_d.py): K of
the demos intact (`--k`, of 10 20 40 80), every other one corrupted in place (`--kind ou|bias`), in the same folder
per role and with the same tuning file as setting (c); `--only` names arms (vanilla good_only oracle_good_only
clean_ceiling ambient binary continuous guided ambient_balanced ...: setting_d.ARMS). Reports:
<output_dir>/<role>/setting_d.{json,md,png} (and setting_d_<role>.* in --results_dir), with the headroom
H(K) = ceiling - good-only and each arm's R.

    python examples/run_pusht_comparison.py --setting d --role dev --kind ou --only vanilla good_only oracle_good_only clean_ceiling
"""

import argparse
import os
from pathlib import Path

from lerobot_contrastive_harness.experiments import protocol, report_c, report_d, results, setting_d
from lerobot_contrastive_harness.experiments.grid_c import SettingCRunner
from lerobot_contrastive_harness.experiments.grid_d import SettingDRunner
from lerobot_contrastive_harness.experiments.runner import GridRunner
from lerobot_contrastive_harness.experiments.variants import EVAL_SEED, PROFILES, TRAIN_SEED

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
                        help="run only these variants, e.g. b_vanilla b_diffusion b_binary_critic (setting c: base names "
                        "such as c_vanilla c_bias_ambient, every training seed, or headline; setting d: arms such as "
                        "vanilla good_only oracle_good_only clean_ceiling)")  # fmt: skip
    parser.add_argument("--eval_seed", type=int,
                        help=f"first env seed of every evaluation (default {EVAL_SEED}; setting c: the role's); "
                        "another value re-checks the trained policies on other seeds, reported as "
                        "comparison_seed<k>.*")  # fmt: skip
    parser.add_argument(
        "--setting",
        choices=["ab", "c", "d"],
        default="ab",
        help="ab: settings (a), (b), the peer and the ablations; c: the demos corrupted in place; d: scarce good demos",
    )
    c = parser.add_argument_group("settings c and d")
    c.add_argument("--role", choices=sorted(protocol.ROLES), help="dev (values are chosen) or test (reported)")
    c.add_argument("--data_seed", type=int, help="the corruption seed (default: the role's)")
    c.add_argument(
        "--train_seeds",
        type=int,
        nargs="+",
        default=[TRAIN_SEED],
        help="lerobot-train --seed of each training of the headline recipes (others: the first)",
    )
    c.add_argument("--tuning", type=Path, help="the dev tuning file (default <output_dir>/dev/tuning.json)")
    for key, (default, recipe, kind) in protocol.TUNABLE.items():
        c.add_argument(f"--{key}", type=kind, help=f"dev only: {key} of the {recipe or 'headline'} recipe (default: "
                       f"the dev tuning file's choice, else {default})")  # fmt: skip
    c.add_argument("--sweep", nargs="+", metavar="KEY_THEN_VALUES",
                   help=f"dev only: train and evaluate each candidate VALUE of KEY ({', '.join(protocol.TUNABLE)}) and "
                   f"write the chosen one into the tuning file ({protocol.SELECTION_RULE})")  # fmt: skip
    c.add_argument("--carry_results", type=Path, metavar="REPORT_JSON",
                   help="an earlier report of this role's grid (e.g. benchmarks/results/setting_d_dev.json): its "
                   "evaluations stand in for runs not finished in --output_dir, so new arms pair against them")  # fmt: skip
    c.add_argument("--sweep_seeds", type=int, nargs="+", help="training seeds of a sweep (default: the first)")
    d = parser.add_argument_group("setting d")
    d.add_argument("--k", type=int, nargs="+", choices=setting_d.K_VALUES, metavar="K",
                   help=f"run only these K (intact demos; default all of {list(setting_d.K_VALUES)})")  # fmt: skip
    d.add_argument("--kind", nargs="+", choices=list(setting_d.KINDS),
                   help="run only these kinds of corruption (default: both)")  # fmt: skip
    parser.add_argument("--eval_teacher", action="store_true",
                        help="also evaluate every teacher (N = 1), for student vs teacher (setting d: of the arms run)")  # fmt: skip
    parser.add_argument("--workers", type=int, default=2, help="command chains run at a time (2 on 2 cores)")
    parser.add_argument("--results_dir", type=Path, help="also write comparison.{json,md,png} here")
    parser.add_argument("--report_only", action="store_true",
                        help="rewrite the tables and chart from the finished evaluations (teachers' included when "
                        "evaluated); train nothing")  # fmt: skip
    args = parser.parse_args()
    if not args.simulate and not args.report_only and not args.zarr_path.exists():
        parser.error(f"no demos at {args.zarr_path}: pass --zarr_path or --simulate")
    os.environ["HF_HUB_OFFLINE"] = "1"
    if args.setting != "d" and (args.k or args.kind):
        parser.error("--k and --kind belong to --setting d")
    if args.setting == "c":
        setting_c(parser, args)
        return
    if args.setting == "d":
        setting_d_main(parser, args)
        return
    if args.role or args.sweep or args.data_seed is not None or args.tuning or args.carry_results:
        parser.error("--role, --sweep, --data_seed, --tuning and --carry_results belong to --setting c or d")
    runner = GridRunner(
        PROFILES[args.profile],
        args.output_dir,
        zarr_path=None if args.simulate else args.zarr_path,
        simulate=tuple(args.simulate) if args.simulate else None,
        eval_seed=EVAL_SEED if args.eval_seed is None else args.eval_seed,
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


def setting_c(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Setting (c): a sweep (dev), the grid or its report, of one role."""
    if args.role is None:
        parser.error("--setting c needs --role dev|test")
    if args.best_mode or args.eval_teacher:
        parser.error("--best_mode and --eval_teacher belong to --setting ab (setting c: --best_recipe)")
    given = {key: getattr(args, key) for key in protocol.TUNABLE if getattr(args, key) is not None}
    try:
        sweep = None
        if args.sweep:
            key, *texts = args.sweep
            sweep = key, [protocol.parse_value(key, t) for t in texts]
        runner = role_runner(SettingCRunner, args, given)
        if sweep:
            if args.only or args.report_only:
                parser.error("--sweep runs its own candidates: drop --only / --report_only")
            chosen = runner.run_sweep(*sweep, args.sweep_seeds)
            print(f"[sweep {sweep[0]}] {'chosen ' + repr(chosen['value']) if 'value' in chosen else 'partial'}: "
                  f"{runner.tuning_file}")  # fmt: skip
            return
        summary = runner.report() if args.report_only else runner.run_grid(set(args.only) if args.only else None)
    except ValueError as e:
        parser.error(str(e))
    if args.report_only and not summary["rows"]:
        parser.error(f"no finished evaluation in {runner.out}: nothing to report")
    print(report_c.markdown(summary))


def role_runner(runner_class, args: argparse.Namespace, given: dict):
    """A setting (c) or (d) runner of the role, seeds, tuning, data and report folders the flags name."""
    return runner_class(
        PROFILES[args.profile], args.output_dir, args.role, args.train_seeds,
        args.tuning or args.output_dir / "dev" / "tuning.json", given, data_seed=args.data_seed,
        eval_seed=args.eval_seed, zarr_path=None if args.simulate else args.zarr_path,
        simulate=tuple(args.simulate) if args.simulate else None,
        report_dirs=(args.results_dir,) if args.results_dir else (), workers=args.workers,
        carry=args.carry_results,
    )  # fmt: skip


def setting_d_main(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Setting (d): the selected arms, K and kinds of one role's grid, or its report."""
    if args.role is None:
        parser.error("--setting d needs --role dev|test")
    if args.best_mode or args.sweep:
        parser.error("--best_mode and --sweep do not apply to --setting d")
    given = {key: getattr(args, key) for key in protocol.TUNABLE if getattr(args, key) is not None}
    try:
        runner = role_runner(SettingDRunner, args, given)
        runner.eval_teacher = args.eval_teacher  # teachers beside their students; reported wherever evaluated
        if args.report_only:
            summary = runner.report()
        else:
            summary = runner.run_grid(args.only, args.k, args.kind)
    except ValueError as e:
        parser.error(str(e))
    if args.report_only and not summary["rows"]:
        parser.error(f"no finished evaluation in {runner.out}: nothing to report")
    print(report_d.markdown(summary))


if __name__ == "__main__":
    main()
