"""Label quality when good demonstrations are a minority: K of the 206 real Push-T demos kept intact, the rest bad.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 .venv/bin/python benchmarks/label_quality_scarce.py [--quick]

Sets (ground truth known): K in {10, 20, 40, 80} intact and every other demo corrupted in place
(`corrupt(keep_intact=K)`), plus K = 155 (a quarter bad) and K = 206 (none bad); bad kinds: OU noise and
held-bias noise at their defaults, and demos truncated at 40-70 % of their length (a kind no noise recipe makes);
data seeds 1 and 7. For every labelling mode and statistic (`scoring.STATISTICS`, k = 3, lower outliers bad):
recall and precision of "bad", or the error the statistic raises. Targets: recall >= 0.9 and precision >= 0.9 at
every K. Writes `benchmarks/results/label_quality_scarce.{json,md}` (about 3 min on one core; `--quick`: K = 20 and
206, OU, one seed, score mode).
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.label_quality import ZARR, episode_frames, metrics, truncate  # noqa: E402
from lerobot_contrastive.annotation.annotate import MODES, annotate_frames, default_statistic  # noqa: E402
from lerobot_contrastive.annotation.corruption import corrupt  # noqa: E402
from lerobot_contrastive.annotation.scoring import DEFAULT_STATISTIC, STATISTICS  # noqa: E402
from lerobot_contrastive.data.zarr_import import read_zarr_episodes  # noqa: E402
from lerobot_contrastive_harness.benchmarking.results import markdown_table, write_results  # noqa: E402

INTACT = (10, 20, 40, 80, 155, 206)
KINDS = ("ou", "bias", "truncated")
SEEDS = (1, 7)
TARGET = 0.9


def truncated(episodes, keep_intact: int, seed: int) -> tuple[list, np.ndarray]:
    """Every episode but `keep_intact` (drawn by `seed`) cut to a uniform 40-70 % of its frames."""
    rng = np.random.default_rng(seed)
    bad = np.ones(len(episodes), dtype=bool)
    bad[rng.permutation(len(episodes))[:keep_intact]] = False
    return truncate(episodes, bad, rng.uniform(0.4, 0.7, len(episodes))), bad


def rows_for(episodes, kind: str, k_intact: int, seed: int, modes, statistics) -> list[dict]:
    if kind == "truncated":
        eps, bad = truncated(episodes, k_intact, seed)
    else:
        made = corrupt(episodes, None, seed, kind, keep_intact=k_intact)
        eps, bad = made.episodes, made.corrupted
    frames = episode_frames(eps)
    rows = []
    for mode in modes:
        for statistic in statistics:
            row = {"kind": kind, "intact": int(k_intact), "seed": int(seed), "mode": mode, "statistic": statistic}
            try:
                table, _ = annotate_frames(frames, mode=mode, statistic=statistic)
            except ValueError as err:
                rows.append(row | {"error": str(err).split(":")[0]})
                continue
            rows.append(row | metrics(bad, table["label"].to_numpy() == 0, table["value"].to_numpy()))
    return rows


def meets(r: dict) -> bool:
    return "error" not in r and bool(r["recall"] >= TARGET and r["precision"] >= TARGET)


def summary(rows: list[dict]) -> list[dict]:
    """Per mode and statistic: the worst recall and precision over every set with bad demos, sets meeting both."""
    out = []
    for mode in dict.fromkeys(r["mode"] for r in rows):
        for statistic in dict.fromkeys(r["statistic"] for r in rows):
            mine = [r for r in rows if r["mode"] == mode and r["statistic"] == statistic and r["intact"] < 206]
            ok = [r for r in mine if "error" not in r]
            clean = [r for r in rows if r["mode"] == mode and r["statistic"] == statistic and r["intact"] == 206]
            out.append({"mode": mode, "statistic": statistic, "sets": len(mine), "sets_meeting": int(sum(map(meets, mine))),
                        "errors": len(mine) - len(ok),
                        "min_recall": min((r["recall"] for r in ok), default=None),
                        "min_precision": min((r["precision"] for r in ok), default=None),
                        "clean_labelled_bad_max": max((r.get("n_labelled_bad", 0) for r in clean), default=None)})  # fmt: skip
    return out


def render(rows: list[dict], summ: list[dict], seconds: float) -> str:
    def num(x):
        return "-" if x is None else f"{x:.2f}"

    head = ["mode", "statistic", "sets meeting recall & precision >= 0.9", "min recall", "min precision", "errors",
            "clean demos labelled bad (of 206)"]  # fmt: skip
    table = markdown_table(head, [[s["mode"], f"`{s['statistic']}`" + (" (default)" if s["statistic"] == default_statistic(s["mode"]) else ""),
                                   f"{s['sets_meeting']} / {s['sets']}", num(s["min_recall"]), num(s["min_precision"]),
                                   s["errors"], s["clean_labelled_bad_max"]] for s in summ])  # fmt: skip
    default = [r for r in rows if r["statistic"] == DEFAULT_STATISTIC and r["mode"] == "score"]
    detail = markdown_table(["bad kind", "intact K", "seed", "recall", "precision", "labelled bad"],
                            [[r["kind"], r["intact"], r["seed"], num(r.get("recall")), num(r.get("precision")),
                              r.get("n_labelled_bad", r.get("error"))] for r in default])  # fmt: skip
    return (f"{table}\n\nThe default (`{DEFAULT_STATISTIC}`, mode score) per set:\n\n{detail}\n\n"
            f"{len(rows)} labellings in {seconds:.0f} s.")  # fmt: skip


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out_dir", type=Path, default=REPO / "benchmarks" / "results")
    args = parser.parse_args(argv)
    episodes = read_zarr_episodes(ZARR, None)
    grid = [(kind, k, seed) for kind in KINDS for k in INTACT for seed in SEEDS]
    modes, statistics = MODES, STATISTICS
    if args.quick:
        grid, modes = [("ou", 20, 1), ("ou", 206, 1)], ("score",)
    start, rows = time.perf_counter(), []
    for kind, k, seed in tqdm(grid, desc="label sets"):
        rows += rows_for(episodes, kind, k, seed, modes, statistics)
    seconds = time.perf_counter() - start
    summ = summary(rows)
    name = "label_quality_scarce_quick" if args.quick else "label_quality_scarce"
    write_results(args.out_dir, name, {"rows": rows, "summary": summ, "target": TARGET, "seconds": round(seconds, 1)},
                  "Labels when good demonstrations are a minority", render(rows, summ, seconds))  # fmt: skip


if __name__ == "__main__":
    main()
