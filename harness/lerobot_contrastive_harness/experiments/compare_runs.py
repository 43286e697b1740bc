"""Two runs of one role report, paired by episode and training seed, where the report's tables do not pair them.

    python -m lerobot_contrastive_harness.experiments.compare_runs benchmarks/results/setting_d_test.json \
        d_k10_ambient_from_1_adds_good_share_N1 d_k10_ambient_adds_good_share_N1

Runs are the report's pooled-run keys (`<base>_N<n>`, as its "Every run" table names them); the difference is
`pooled.pooled_difference` over the training seeds both have, as the claims tables read it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lerobot_contrastive_harness.experiments.pooled import pooled_difference
from lerobot_contrastive_harness.experiments.report_c import by_run


def compare(report: dict, a: str, b: str) -> dict:
    """a - b of `report` (a role report's summary), paired; ValueError naming a run the report lacks or two runs
    with no training seed in common."""
    runs = by_run(report["rows"])
    for name in (a, b):
        if name not in runs:
            raise ValueError(f"no run {name!r} in the report; known: {sorted(runs)}")
    diff = pooled_difference(runs[a], runs[b])
    if diff is None:
        raise ValueError(f"{a} (seeds {sorted(runs[a])}) and {b} (seeds {sorted(runs[b])}) share no training seed")
    return diff


def line(a: str, b: str, d: dict) -> str:
    per = ", ".join(f"{s}: {v:+.3f}" for s, v in d["per_seed_diff"].items())
    return (f"{a} - {b}: {d['diff']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}] over {d['n_pairs']} paired "
            f"episodes (per seed {per}); pc_success {d['success_diff']:+.1f} points "
            f"[{d['success_ci95'][0]:+.1f}, {d['success_ci95'][1]:+.1f}]")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("report", type=Path, help="a role report (setting_<x>_<role>.json)")
    parser.add_argument("a", help="run key, e.g. d_k10_ambient_from_1_adds_good_share_N1")
    parser.add_argument("b", help="the run it is compared against")
    args = parser.parse_args(argv)
    try:
        print(line(args.a, args.b, compare(json.loads(args.report.read_text()), args.a, args.b)))
    except ValueError as e:
        parser.error(str(e))


if __name__ == "__main__":
    main()
