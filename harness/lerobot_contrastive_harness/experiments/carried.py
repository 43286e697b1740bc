"""Evaluations of an earlier report of the same grid, carried into this one (`--carry_results`).

A role's grid takes hours and its output folder stays on the machine that ran it; its report
(`benchmarks/results/setting_<x>_<role>.json`) keeps every row with its per-episode rewards. A later run on another
machine reads that report, so new arms are paired by episode against baselines it does not retrain. A row is
carried only where this machine has no finished evaluation of its run and the run's recipe (label, mode, flags) is
the one the grid would train today; the report names the file, its commit and machine.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from lerobot_contrastive_harness.experiments.variants import Variant

# What must match between the earlier report and this grid for its rows to be comparable.
MUST_MATCH = ("setting", "protocol", "profile_settings", "eval_episodes")


@dataclass(frozen=True)
class Carried:
    """The rows (`run` -> row) of an earlier report, its labels against ground truth, random floor and source."""

    rows: dict[str, dict]
    labels: dict[str, dict]
    random_floor: dict | None
    source: dict

    def row(self, run: str, variant: Variant) -> dict | None:
        """The carried row of evaluation `run` if the earlier report has it with `variant`'s recipe (its label, mode
        and flags, as the report's rows record them), else None; tagged `carried_from` with the report it first
        came from (a row carried twice keeps its first source)."""
        row = self.rows.get(run)
        recipe = {"label": variant.label, "mode": variant.mode, "flags": list(variant.flags)}
        if row is None or any(row.get(k) != v for k, v in recipe.items()):
            return None
        return {"carried_from": self.source, **row}


def read(path: Path) -> dict:
    """The earlier report at `path` (its "tuning" record: the tuned values it ran with); ValueError if missing."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"--carry_results {path}: no such report")
    return json.loads(path.read_text())


def _without_new_defaults(mine, theirs):
    """`mine` without the keys `theirs` (the earlier report's dict) lacks and `mine` leaves at None: a profile field
    added since that report, at its "off" default, changes nothing the report measured."""
    if not isinstance(mine, dict) or not isinstance(theirs, dict):
        return mine
    return {k: v for k, v in mine.items() if k in theirs or v is not None}


def load(path: Path, expected: dict, report: dict | None = None) -> Carried:
    """The report at `path` (`report`: as `read` gave it), checked against this grid's `expected` values of
    `MUST_MATCH` (a mismatch: ValueError naming the field, since rows of other seeds or budgets are not
    comparable)."""
    path = Path(path)
    report = read(path) if report is None else report
    for key in MUST_MATCH:
        mine = _without_new_defaults(json.loads(json.dumps(expected[key])), report.get(key))  # tuples as lists
        if report.get(key) != mine:
            raise ValueError(f"--carry_results {path}: its {key} {report.get(key)!r} is not this grid's {mine!r}; "
                             "its rows are not comparable")  # fmt: skip
    source = {"file": str(path), **{k: report.get(k) for k in ("commit", "date", "machine")}}
    rows = {r["run"]: r for r in report.get("rows", [])}
    return Carried(rows, report.get("labels_vs_ground_truth", {}), report.get("random_floor"), source)
