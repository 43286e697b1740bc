"""The Push-T comparison of issue 5 in one command: datasets, training, evaluation, tables and bar chart.

    python examples/run_pusht_comparison.py --profile=cpu --output_dir=outputs/pusht_comparison

Trains every variant (setting (b): vanilla, good-only, contrastive binary / continuous; setting (a): vanilla and
the best contrastive mode of (b)) with stock lerobot-train, evaluates each with stock lerobot-eval on the same
env seeds, and writes results.json, comparison.md and comparison.png into the output folder (and into
--results_dir when given). Rerunning the command resumes: finished datasets, variants and evaluations are kept.
"""

import argparse
import os
from pathlib import Path

from lerobot_contrastive.experiments import results
from lerobot_contrastive.experiments.runner import GridRunner
from lerobot_contrastive.experiments.variants import PROFILES

DEFAULT_ZARR = Path(__file__).resolve().parents[1].parent / "shared/data/pusht/pusht_cchi_v7_replay.zarr"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", choices=sorted(PROFILES), default="cpu")
    parser.add_argument("--output_dir", type=Path, default=Path("outputs/pusht_comparison"))
    parser.add_argument("--zarr_path", type=Path, default=DEFAULT_ZARR, help="the 206 real Push-T demos")
    parser.add_argument(
        "--simulate",
        type=int,
        nargs=2,
        metavar=("EPISODES", "STEPS"),
        help="use scripted gym-pusht episodes instead of the zarr (tests, no shared data)",
    )
    parser.add_argument(
        "--best_mode",
        choices=["binary", "continuous"],
        help="contrastive mode of setting (a); default: the best of setting (b)",
    )
    parser.add_argument("--only", nargs="+", metavar="VARIANT", help="run only these variants, e.g. b_vanilla a_binary")
    parser.add_argument("--results_dir", type=Path, help="also write comparison.{json,md,png} here")
    args = parser.parse_args()

    os.environ["HF_HUB_OFFLINE"] = "1"
    runner = GridRunner(
        PROFILES[args.profile],
        args.output_dir,
        zarr_path=None if args.simulate else args.zarr_path,
        simulate=tuple(args.simulate) if args.simulate else None,
    )
    summary = runner.run_grid(args.best_mode, set(args.only) if args.only else None)
    for target in filter(None, (args.output_dir, args.results_dir)):
        results.write_report(summary, target)
    print(results.markdown(summary))


if __name__ == "__main__":
    main()
