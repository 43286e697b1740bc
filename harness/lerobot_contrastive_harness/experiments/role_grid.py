"""A grid of one role of the protocol (`protocol.ROLES`: dev chooses values, test reports them), once per training
seed, in a folder of its own: what settings (c) (`grid_c.SettingCRunner`) and (d) (`grid_d.SettingDRunner`) share.

Layout under `<output_dir>/<role>/` as GridRunner's (`data/`, `logs/`, `runs/<run>/`, `evals/<run>_N<n>/`); the
data seed and env seeds are the role's; the tuned values come from the dev tuning file (`protocol.tuning`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from lerobot_contrastive_harness.experiments import carried, protocol, results
from lerobot_contrastive_harness.experiments.recipes import base_name
from lerobot_contrastive_harness.experiments.runner import GridRunner
from lerobot_contrastive_harness.experiments.scheduler import Job
from lerobot_contrastive_harness.experiments.variants import Profile, Variant, run_name
from lerobot_contrastive_harness.run_info import machine_info


class RoleGridRunner(GridRunner):
    """The grid `grid()` of one role (`protocol.ROLES`; `data_seed` / `eval_seed` override its seeds) with tuned
    values `given` (dev only) or read from `tuning_file`, once per training seed in `train_seeds`; `carry`: an
    earlier report of this grid whose evaluations stand in for the runs not finished on this disk (`carried`)."""

    def __init__(self, profile: Profile, output_dir: Path, role: str, train_seeds: list[int],
                 tuning_file: Path, given: dict | None = None, data_seed: int | None = None,
                 eval_seed: int | None = None, carry: Path | None = None, **kwargs):  # fmt: skip
        r = protocol.ROLES[role]
        data_seed = r.data_seed if data_seed is None else data_seed
        eval_seed = r.eval_seed if eval_seed is None else eval_seed
        self.tuning_file = Path(tuning_file)
        dev = protocol.read_tuning_file(self.tuning_file)["protocol"]
        if role == "test":
            protocol.check_test_seeds(data_seed, (eval_seed, eval_seed + profile.eval_episodes - 1), dev)
        super().__init__(profile, Path(output_dir) / role, data_seed=data_seed, eval_seed=eval_seed, **kwargs)
        self.suffix = ""  # the role's folder separates the seeds
        if len(set(train_seeds)) != len(train_seeds) or not train_seeds:
            raise ValueError(f"train_seeds must be distinct and at least one, got {train_seeds}")
        self.role, self.train_seeds = role, list(train_seeds)
        earlier = None if carry is None else carried.read(carry)
        self.tuning = protocol.tuning(role, given or {}, self.tuning_file, (earlier or {}).get("tuning"), str(carry))
        self._variants = self.grid()
        self._only: set[str] | None = None
        self.carried = None if carry is None else carried.load(carry, {
            "setting": self._variants[0][1].setting, "protocol": self.protocol_record,
            "profile_settings": results.profile_dict(profile), "eval_episodes": profile.eval_episodes}, earlier)  # fmt: skip

    def grid(self) -> list[tuple[str, Variant]]:
        """(group, variant) of the whole grid in the runner's priority order."""
        raise NotImplementedError

    @property
    def protocol_record(self) -> dict:
        return {"role": self.role, "data_seed": self.data_seed,
                "eval_seeds": [self.eval_seed, self.eval_seed + self.profile.eval_episodes - 1]}  # fmt: skip

    # ------------------------------------------------------------------------------------------- grid
    def selected(self) -> list[tuple[str, Variant]]:
        """(group, variant) of the grid, restricted to `only` (base names, every seed)."""
        return [(g, v) for g, v in self._variants if self._only is None or base_name(v) in self._only]

    def _expected(self) -> list[tuple[Variant, int | None, bool]]:
        """Every evaluation of the whole grid (the report is partial until each exists, whatever `only` ran)."""
        return [(v, n, False) for _, v in self._variants for n in v.decodings]

    def rows(self) -> list[dict]:
        """Rows of every finished student evaluation of the grid, in the grid's order, then of every teacher
        evaluated (`eval_teacher`: the EDM teacher, N = 1), which the grid does not require."""
        students = [r for v, n, t in self._expected() if (r := self._row(v, n, t)) is not None]
        return students + [r for _, v in self._variants if (r := self._row(v, 1, True)) is not None]

    def chain(self, v: Variant, after: tuple[str, ...] = ()) -> list[Job]:
        """Training (after the jobs `after`), then evaluation, of variant `v`."""
        return [Job(f"train {v.name}", lambda: self.train(v), after),
                Job(f"eval {v.name}", lambda: self.evaluate(v), (f"train {v.name}",))]  # fmt: skip

    # ----------------------------------------------------------------------------------------- report
    def _row(self, variant: Variant, n: int | None, teacher: bool = False) -> dict | None:
        """The row of a finished evaluation on disk, else the carried one of the same run and recipe, else None."""
        row = super()._row(variant, n, teacher)
        if row is None and self.carried is not None:
            return self.carried.row(run_name(variant.name, n, teacher), variant)
        if row is not None:
            group = next((g for g, v in self._variants if v.name == variant.name), "sweep")
            row.update(base=base_name(variant), train_seed=variant.seed, grid=group,
                       group="peer" if variant.is_peer else "main", flags=list(variant.flags))  # fmt: skip
        return row

    def role_summary(self, setting: str) -> dict:
        """The summary fields every role grid reports: protocol, seeds, tuned values, progress, datasets, floor and
        the rows of every finished evaluation of the grid."""
        p, rows = self.profile, self.rows()
        done = sum(r["policy_stage"] != "teacher" for r in rows)  # teachers are not part of the grid
        made = self.data.made()
        floor_path = self.out / "random_floor.json"
        floor = json.loads(floor_path.read_text()) if floor_path.exists() else None
        moved = [r for r in rows if "carried_from" in r]
        sources = []
        for r in moved:
            if r["carried_from"] not in sources:
                sources.append(r["carried_from"])
        return {
            "setting": setting, "profile": p.name, "profile_settings": results.profile_dict(p),
            "protocol": self.protocol_record, "train_seeds": self.train_seeds, "eval_episodes": p.eval_episodes,
            "tuning": self.tuning.record(), "selection_rule": protocol.SELECTION_RULE,
            "partial": done < len(self._expected()),
            "progress": {"done": done, "total": len(self._expected())},
            "data": {name: {"root": str(ref.root), "episodes": ref.num_episodes()} for name, ref in made.items()},
            "random_floor": floor or (self.carried.random_floor if self.carried else None), "rows": rows,
            "carried": {"runs": [r["run"] for r in moved], "sources": sources} if moved else None,
        }  # fmt: skip

    def labels_here_or_carried(self, here: dict[str, dict]) -> dict[str, dict]:
        """Labels against ground truth of the datasets made here (`here`), else as the carried report has them."""
        return {**(self.carried.labels if self.carried else {}), **here}

    def write_reports(self, stem: str, write: Callable[[dict, Path, str], object],
                      chart: Callable[[dict, Path], object]) -> dict:  # fmt: skip
        """The summary with the run's command, commit, machine and date, written as `<stem>.{json,md}` by `write`
        and `<stem>.png` by `chart` into the role folder and as `<stem>_<role>.*` into each of `report_dirs`."""
        summary = {**machine_info(), **self.summary()}
        targets = [(self.out, stem), *((d, f"{stem}_{self.role}") for d in self.report_dirs)]
        for target, name in targets:
            write(summary, target, name)
        results.write_copies([t / f"{name}.png" for t, name in targets], lambda tmp: chart(summary, tmp))
        return summary
