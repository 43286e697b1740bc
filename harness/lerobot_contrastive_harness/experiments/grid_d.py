"""Runs setting (d), scarce good demos: the GridRunner's chains (stock lerobot-train / lerobot-eval, `workers` at a
time, resumable by marker files) on the scarce_* datasets, once per training seed, in a folder per role.

Layout under `<output_dir>/<role>/` as setting (c)'s (`data/`, `logs/`, `runs/<run>/`, `evals/<run>_N<n>/`), plus
`setting_d.{json,md,png}` (the report, rewritten after every evaluation, `"partial": true` until every evaluation
of the grid exists). The tuned values of the recipes come from the dev tuning file, as in setting (c).
"""

from __future__ import annotations

from lerobot_contrastive_harness.experiments import chart_d, report_d, setting_d
from lerobot_contrastive_harness.experiments.datasets import label_agreement_in_place, scarce
from lerobot_contrastive_harness.experiments.role_grid import RoleGridRunner
from lerobot_contrastive_harness.experiments.scheduler import Job
from lerobot_contrastive_harness.experiments.variants import Variant

SOURCES = {f"{scarce(kind, k)}_annotated": scarce(kind, k) for kind in setting_d.KINDS for k in setting_d.K_VALUES}


class SettingDRunner(RoleGridRunner):
    """Setting (d) for one role (`protocol.ROLES`; `data_seed` / `eval_seed` override its seeds), every arm, K and
    kind of corruption, once per training seed in `train_seeds`; `jobs` picks which of them run."""

    def grid(self) -> list[tuple[str, Variant]]:
        return setting_d.grid(self.tuning, self.train_seeds)

    def jobs(self, arms: list[str] | None = None, ks: list[int] | None = None,
             kinds: list[str] | None = None) -> list[Job]:  # fmt: skip
        """The chains of the grid's variants of `arms` (default all) at `ks` and `kinds` (default all), in grid
        order; the ceiling (one run per training seed, whatever the K and kind) when `arms` has it."""
        for name, given, known in (("arms", arms, setting_d.ARMS), ("K", ks, setting_d.K_VALUES),
                                   ("kinds", kinds, tuple(setting_d.KINDS))):  # fmt: skip
            if given is not None and (unknown := set(given) - set(known)):
                raise ValueError(f"unknown setting-(d) {name} {sorted(unknown)}; known: {list(known)}")
        want = {(kind, k, arm) for kind in kinds or setting_d.KINDS for k in ks or setting_d.K_VALUES
                for arm in arms or setting_d.ARMS}  # fmt: skip
        self._only = set()
        for _, v in self._variants:
            kind, k, arm = setting_d.arm_of(setting_d.base_name(v))
            if arm == setting_d.CEILING and setting_d.CEILING in (arms or setting_d.ARMS) or (kind, k, arm) in want:
                self._only.add(setting_d.base_name(v))
        jobs = [Job("random floor", self._floor)]
        for _, v in self.selected():
            jobs += self.chain(v)
        return jobs

    def run_grid(self, arms: list[str] | None = None, ks: list[int] | None = None,
                 kinds: list[str] | None = None) -> dict:  # fmt: skip
        return self.run_jobs(self.jobs(arms, ks, kinds))

    def summary(self) -> dict:
        made = self.data.made()
        labels = {name: label_agreement_in_place(made[name], made[src]) for name, src in SOURCES.items()
                  if name in made and src in made}  # fmt: skip
        summary = self.role_summary("d")
        entries = report_d.headroom(summary["rows"])
        return {**summary, "k_values": list(setting_d.K_VALUES), "kinds": list(setting_d.KINDS),
                "labels_vs_ground_truth": self.labels_here_or_carried(labels), "headroom": entries,
                "claims": report_d.claims(summary["rows"], entries),
                "teachers": report_d.teachers_beside_students(summary["rows"])}  # fmt: skip

    def report(self) -> dict:
        """Rewrites setting_d.{json,md,png} (role folder, and `report_dirs` as setting_d_<role>.*) from disk."""
        with self._report_lock:
            return self.write_reports("setting_d", report_d.write, chart_d.chart)
