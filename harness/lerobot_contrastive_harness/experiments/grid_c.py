"""Runs setting (c) and its dev sweeps: the GridRunner's chains (stock lerobot-train / lerobot-eval, two at a time,
resumable by marker files) on the in-place datasets, once per training seed, in a folder per role.

Layout under `<output_dir>/<role>/` as GridRunner's (`data/`, `logs/`, `runs/<run>/`, `evals/<run>_N<n>/`), plus
`setting_c.{json,md,png}` (the grid's report, `"partial": true` until every evaluation exists) and, for dev,
`tuning.json` (each sweep's candidates and chosen value) and `sweep_<key>.{json,md}`.
"""

from __future__ import annotations

from pathlib import Path

from lerobot_contrastive_harness.experiments import chart_c, protocol, report_c, results, setting_c
from lerobot_contrastive_harness.experiments.datasets import label_agreement_in_place
from lerobot_contrastive_harness.experiments.role_grid import RoleGridRunner
from lerobot_contrastive_harness.experiments.scheduler import Job
from lerobot_contrastive_harness.experiments.variants import Profile, Variant, run_name
from lerobot_contrastive_harness.run_info import machine_info

SOURCES = {"inplace_ou30_annotated": "inplace_ou30", "inplace_ou50_annotated": "inplace_ou50",
           "inplace_bias30_annotated": "inplace_bias30"}  # fmt: skip


class SettingCRunner(RoleGridRunner):
    """Setting (c) for one role (`protocol.ROLES`; `data_seed` / `eval_seed` override its seeds) with tuned values
    `given` (dev only) or read from `tuning_file`, once per training seed in `train_seeds`."""

    def __init__(self, profile: Profile, output_dir: Path, role: str, train_seeds: list[int],
                 tuning_file: Path, given: dict | None = None, data_seed: int | None = None,
                 eval_seed: int | None = None, **kwargs):  # fmt: skip
        super().__init__(profile, output_dir, role, train_seeds, tuning_file, given, data_seed, eval_seed, **kwargs)
        self._sweep: tuple | None = None

    def grid(self) -> list[tuple[str, Variant]]:
        return setting_c.grid(self.tuning, self.train_seeds)

    def budget_variant(self, peer: Variant) -> Variant:
        return setting_c.variant("c_", "vanilla", self.tuning, peer.seed)

    # ------------------------------------------------------------------------------------------- grid
    def jobs(self, only: set[str] | None = None) -> list[Job]:
        """The chains of the selected variants (`only`: base names, or "headline") in grid order; the peer waits for
        c_vanilla's training (of its seed)."""
        known = {setting_c.base_name(v) for _, v in self._variants}
        if only is not None and "headline" in only:  # the headline recipes of p = 0.3 OU, every training seed
            only = (set(only) - {"headline"}) | {setting_c.base_name(v) for g, v in self._variants if g == "headline"}
        if only is not None and (unknown := set(only) - known):
            raise ValueError(f"unknown setting-(c) variants {sorted(unknown)}; known: {sorted(known)}")
        self._only = only
        jobs, names = [Job("random floor", self._floor)], set()
        for _, v in self.selected():
            after = ()
            if v.is_peer:
                budget = self.budget_variant(v)
                after = (f"train {budget.name}",)
                if f"train {budget.name}" not in names:
                    jobs.append(Job(f"train {budget.name}", lambda b=budget: self.train(b)))
            jobs += self.chain(v, after)
            names |= {f"train {v.name}"}
        return jobs

    def run_grid(self, only: set[str] | None = None) -> dict:
        return self.run_jobs(self.jobs(only))

    # ----------------------------------------------------------------------------------------- report
    def summary(self) -> dict:
        made = self.data.made()
        labels = {name: label_agreement_in_place(made[name], made[src]) for name, src in SOURCES.items()
                  if name in made and src in made}  # fmt: skip
        peer_info = [self._trained(v) for _, v in self.selected() if v.is_peer
                     and (self.out / "runs" / v.name / "train.json").exists()]  # fmt: skip
        summary = self.role_summary("c")
        return {**summary, "labels_vs_ground_truth": self.labels_here_or_carried(labels),
                "peer": peer_info[0]["budget"] if peer_info else None,
                "claims": report_c.claims(summary["rows"], self.tuning["best_recipe"])}  # fmt: skip

    def report(self) -> dict:
        """Rewrites setting_c.{json,md,png} (role folder and `report_dirs`, as setting_c_<role>.*) from disk; during a
        sweep, its record instead (`_write_sweep`)."""
        with self._report_lock:
            if self._sweep is not None:
                return self._write_sweep()
            return self.write_reports("setting_c", report_c.write, chart_c.chart)

    # ------------------------------------------------------------------------------------------ sweep
    def run_sweep(self, key: str, values: list, seeds: list[int] | None = None) -> dict:
        """Trains and evaluates (at its default N, dev seeds) the recipe that reads `key` once per candidate value
        and seed, and records the candidates and the chosen value (`protocol.select`) in the tuning file."""
        if self.role != "dev":
            raise ValueError("a sweep chooses a value: run it with --role dev (the test seeds choose nothing)")
        if self.tuning.sources[key] == "given":
            raise ValueError(f"{key} is swept: do not also give it")
        if len(set(values)) != len(values) or len(values) < 2:
            raise ValueError(f"a sweep needs at least two distinct candidates, got {values}")
        if key == "best_recipe" and (bad := set(values) - set(setting_c.CONTRASTIVE)):
            raise ValueError(f"best_recipe candidates must be contrastive recipes {setting_c.CONTRASTIVE}: {bad}")
        seeds = seeds or self.train_seeds[:1]
        candidates = setting_c.sweep_variants(key, values, self.tuning, seeds)
        self._variants = [("sweep", v) for _, v in candidates]
        self._sweep = (key, values, candidates, seeds)
        jobs = []
        for _, v in candidates:  # each at its default N only (the last of its decodings: 4 with a contrast, else 1)
            jobs += [Job(f"train {v.name}", lambda v=v: self.train(v)),
                     Job(f"eval {v.name}", lambda v=v: self.evaluate(v, v.decodings[-1:]), (f"train {v.name}",))]  # fmt: skip
        self.run_jobs(jobs)
        return protocol.read_tuning_file(self.tuning_file)["choices"][key]

    def _write_sweep(self) -> dict:
        """The sweep's candidates (mean over its seeds once each is evaluated) and, when complete, the chosen
        value, into the tuning file and sweep_<key>.json (role folder and `report_dirs`)."""
        key, values, candidates, seeds = self._sweep
        entries = []
        for value in values:
            runs = [v for c, v in candidates if c == value]
            n = runs[0].decodings[-1]
            got = [r for v in runs if (r := self._row(v, n)) is not None]
            done = len(got) == len(runs)
            entries.append({"value": value, "decoding_n": n, "runs": [run_name(v.name, n) for v in runs],
                            "avg_max_reward": sum(r["avg_max_reward"] for r in got) / len(got) if done else None,
                            "pc_success": sum(r["pc_success"] for r in got) / len(got) if done else None,
                            "per_seed": {str(r["train_seed"]): {"avg_max_reward": r["avg_max_reward"],
                                                                "pc_success": r["pc_success"]} for r in got}})  # fmt: skip
        chosen = protocol.select(entries)
        entry = {"candidates": entries, "rule": protocol.SELECTION_RULE, "train_seeds": seeds,
                 "partial": chosen is None, "other_values": {k: v for k, v in self.tuning.values.items() if k != key},
                 **machine_info()}  # fmt: skip
        if chosen is not None:
            entry["value"] = chosen["value"]
        protocol.write_choice(self.tuning_file, key, entry, self.protocol_record)
        for target in (self.out, *self.report_dirs):
            target.mkdir(parents=True, exist_ok=True)
            results.write_json(target / f"sweep_{key}.json", {"key": key, **self.protocol_record, **entry})
        return entry
