"""Runs the comparison grid: console-script subprocesses, two at a time, resumable by marker files.

Layout under the output folder: `data/` (datasets), `logs/` (one log per command), `runs/<variant>/<stage>/`
(lerobot-train output dirs; `runs/<variant>/<stage>.json` marks a finished stage, `runs/<variant>/train.json` a
trained variant), `evals/<run>/` (lerobot-eval output dirs; `eval_info.json` is the marker), `results.json` and
`comparison.{json,md,png}` (everything measured so far, rewritten after every evaluation, `"partial": true`
until every evaluation of the grid exists).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path

from lerobot_contrastive_harness.experiments import results
from lerobot_contrastive_harness.experiments.datasets import (
    MIXED_COPIES,
    DatasetRef,
    Datasets,
    corrupted_subset,
    label_agreement,
)
from lerobot_contrastive_harness.experiments.scheduler import Job, run_jobs
from lerobot_contrastive_harness.experiments.variants import (
    ABLATIONS,
    EVAL_SEED,
    PEER,
    PEER_BUDGET_OF,
    SETTING_B,
    TRAIN_SEED,
    Profile,
    Variant,
    all_variants,
    eval_command,
    peer_command,
    peer_steps,
    run_name,
    setting_a,
    train_command,
)
from lerobot_contrastive_harness.run_info import machine_info

_TQDM = re.compile(r"(\d+)/(\d+) \[")
PROGRESS_EVERY_S = 30.0
STAGES = ("teacher", "distill")


def _bin(name: str) -> str:
    """A console script of this environment (next to the running python), else from PATH."""
    local = Path(sys.executable).with_name(name)
    return str(local) if local.exists() else name


def shell_line(cmd: list[str]) -> str:
    return " ".join(shlex.quote(arg) for arg in cmd)


def _fmt(seconds: float) -> str:
    return f"{int(seconds // 60)}m{int(seconds % 60):02d}s"


def steps_per_second(trace: list[tuple[float, int]], steps: int, wall_s: float) -> float:
    """Training rate from (time, steps done) progress updates: between the first and the last update (start-up
    excluded); the whole run's steps / wall when fewer than two distinct updates arrived."""
    points = [(t, done) for t, done in trace if done > 0]
    if len(points) >= 2 and points[-1][1] > points[0][1] and points[-1][0] > points[0][0]:
        return (points[-1][1] - points[0][1]) / (points[-1][0] - points[0][0])
    return steps / wall_s


# Profile fields that only change how a trained policy is evaluated: a trained folder stays valid across them.
EVAL_ONLY_PROFILE_FIELDS = ("eval_episodes", "eval_batch_size", "eval_async_envs", "eval_episode_length")


def _training_part(recipe: dict | None) -> dict | None:
    """A recipe without the profile's evaluation-only fields (markers written before a field existed compare equal)."""
    if recipe is None:
        return None
    profile = {k: v for k, v in recipe.get("profile", {}).items() if k not in EVAL_ONLY_PROFILE_FIELDS}
    return {**recipe, "profile": profile}


def _unnamed(recipe: dict | None) -> dict | None:
    """A recipe's training part without the variant's name: two runs that compare equal train the same thing."""
    part = _training_part(recipe)
    if part is None:
        return None
    return {**part, "variant": {k: v for k, v in part.get("variant", {}).items() if k != "name"}}


class GridRunner:
    """Trains and evaluates every variant of a profile, `workers` chains at a time; finished work is skipped.

    `eval_seed`: first env seed of every evaluation (other than EVAL_SEED: evaluations and reports get a
    `_seed<k>` suffix, so a re-check on other seeds sits beside the main results). `report_dirs`: where
    comparison.{json,md,png} are also written. `eval_teacher`: also evaluate each variant's teacher (N = 1).
    """

    def __init__(self, profile: Profile, output_dir: Path, zarr_path: Path | None = None,
                 simulate: tuple[int, int] | None = None, data_seed: int = 0, eval_seed: int = EVAL_SEED,
                 report_dirs: tuple[Path, ...] = (), workers: int = 2, eval_teacher: bool = False):  # fmt: skip
        self.profile = profile
        self.out = Path(output_dir).resolve()
        self.data = Datasets(self.out / "data", self.run, zarr_path, simulate, data_seed)
        self.data_seed, self.eval_seed, self.workers = data_seed, eval_seed, workers
        self.suffix = "" if eval_seed == EVAL_SEED else f"_seed{eval_seed}"
        self.report_dirs, self.eval_teacher = tuple(report_dirs), eval_teacher
        self.best_mode: str | None = None
        self.best_mode_source = "best of setting (b) at the largest N"
        self._report_lock = threading.Lock()
        self._procs: set[subprocess.Popen] = set()
        # One OpenMP thread per process: two processes side by side use the 2 cores (measured: 1.75 steps/s each
        # against 2.2 for one process with two threads); spinning threads of an oversubscribed process made a
        # training step ~30x slower on the loaded machine.
        self.env = {"OMP_NUM_THREADS": "1", **os.environ, "HF_HUB_OFFLINE": "1"}

    # --------------------------------------------------------------------------------- subprocesses
    def run(self, cmd: list[str], log_name: str | None = None, label: str = "",
            trace: list[tuple[float, int]] | None = None) -> float:  # fmt: skip
        """Runs a console script, logging its output; prints progress lines. Returns its wall time (s).

        `trace`: receives (seconds since start, steps done) of each tqdm progress update.
        """
        cmd = [_bin(cmd[0]), *cmd[1:]]
        logs = self.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        log_path = logs / f"{log_name or Path(cmd[0]).name}.log"
        print(f"[{label or Path(cmd[0]).name}] $ {shell_line(cmd)}", flush=True)
        start = last = time.perf_counter()
        with open(log_path, "w") as log:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=self.env, bufsize=0)
            self._procs.add(proc)
            try:
                buffer = b""
                while chunk := proc.stdout.read(4096):
                    log.write(chunk.decode(errors="replace"))
                    buffer = (buffer + chunk)[-8192:]
                    now = time.perf_counter()
                    if trace is not None and (found := _TQDM.findall(chunk.decode(errors="replace"))):
                        trace.append((now - start, int(found[-1][0])))
                    if label and now - last >= PROGRESS_EVERY_S:
                        last = now
                        self._progress(label, buffer.decode(errors="replace"), now - start)
                rc = proc.wait()
            finally:
                self._procs.discard(proc)
        if rc != 0:
            tail = log_path.read_text()[-3000:]
            raise RuntimeError(f"command failed (exit {rc}), log {log_path}:\n{tail}")
        return time.perf_counter() - start

    def _progress(self, label: str, text: str, elapsed: float) -> None:
        found = _TQDM.findall(text)
        if not found:
            print(f"[{label}] {_fmt(elapsed)} elapsed", flush=True)
            return
        done, total = map(int, found[-1])
        rate = elapsed / max(done, 1)
        print(f"[{label}] {done}/{total}, {rate:.2f} s/it, eta {_fmt((total - done) * rate)}", flush=True)

    def stop(self) -> None:
        """Terminates the running subprocesses (on an interrupt of the grid)."""
        for proc in list(self._procs):
            proc.terminate()

    # -------------------------------------------------------------------------------- shared steps
    def _train_stage(self, cmd: list[str], stage_dir: Path, log_name: str, label: str,
                     trace: list | None = None) -> dict:  # fmt: skip
        """Runs one lerobot-train command into `stage_dir` (cleared first): wall time, final losses, command."""
        shutil.rmtree(stage_dir, ignore_errors=True)  # an interrupted stage restarts from scratch
        wall = self.run(cmd, log_name, label=label, trace=trace)
        log = (self.out / "logs" / f"{log_name}.log").read_text()
        return {"wall_s": wall, "final_losses": results.final_losses(log), "command": shell_line(cmd)}

    def _eval_once(self, cmd: list[str], eval_dir: Path, log_name: str, label: str) -> tuple[Path, float | None, bool]:
        """Runs a lerobot-eval command into `eval_dir` unless its eval_info.json exists.

        Returns the eval_info.json path, the run's wall time (None if it was evaluated without a timing file)
        and whether it ran now. An evaluation recorded with another command is an error (stale output folder).
        """
        info_path, timing = eval_dir / "eval_info.json", eval_dir / "wall_s.json"
        ran = not info_path.exists()
        if ran:
            shutil.rmtree(eval_dir, ignore_errors=True)
            seconds = self.run(cmd, log_name, label=label)
            results.write_json(timing, {"wall_s": seconds, "command": shell_line(cmd)})
        recorded = json.loads(timing.read_text()) if timing.exists() else {}
        if recorded.get("command", shell_line(cmd)) != shell_line(cmd):
            raise RuntimeError(f"{eval_dir} was evaluated with another command:\n  {recorded['command']}\nnot\n  "
                               f"{shell_line(cmd)}\nuse another --output_dir or delete it")  # fmt: skip
        return info_path, recorded.get("wall_s"), ran

    # ------------------------------------------------------------------------ single runs (benchmarks)
    def train_once(self, name: str, variant: Variant, profile: Profile, dataset: DatasetRef, stage: str,
                   teacher_path: str | None = None, extra: list[str] = ()) -> dict:  # fmt: skip
        """One lerobot-train stage into runs/<name>, unless its marker exists: checkpoint, wall time, losses."""
        run_dir = self.out / "runs" / name
        marker = run_dir / "train.json"
        if not marker.exists():
            cmd = train_command(variant, profile, dataset.repo_id, str(dataset.root), str(run_dir), stage,
                                teacher_path=teacher_path) + list(extra)  # fmt: skip
            info = self._train_stage(cmd, run_dir, name, f"{name} train")
            info["checkpoint"] = str(run_dir / "checkpoints" / "last" / "pretrained_model")
            results.write_json(marker, info)
        return json.loads(marker.read_text())

    def evaluate_once(self, name: str, checkpoint: str, num_candidates: int | None, extra: list[str] = ()) -> dict:
        """One lerobot-eval into evals/<name> on the grid's env seeds, unless done: per-episode metrics."""
        eval_dir = self.out / "evals" / name
        cmd = eval_command(checkpoint, self.profile, num_candidates, str(eval_dir), self.eval_seed) + list(extra)
        info_path, wall, _ = self._eval_once(cmd, eval_dir, f"{name}_eval", f"{name} eval")
        metrics = results.episode_metrics(info_path, self.eval_seed)
        return {**metrics, "eval_wall_s": wall, "eval_command": shell_line(cmd)}

    # ------------------------------------------------------------------------------------- training
    def _recipe(self, variant: Variant) -> dict:
        """What a trained variant depends on; a marker with another recipe is a stale output folder."""
        spec = asdict(variant)
        if not spec["intact_only"]:  # absent from the markers written before the field existed: they stay valid
            del spec["intact_only"]
        recipe = {"profile": results.profile_dict(self.profile), "variant": spec, "train_seed": spec.pop("seed")}
        return json.loads(json.dumps(recipe))  # as read back from a marker (tuples as lists)

    def _trained(self, variant: Variant) -> dict | None:
        marker = self.out / "runs" / variant.name / "train.json"
        if not marker.exists():
            return None
        info = json.loads(marker.read_text())
        if _training_part(info.get("recipe")) != _training_part(self._recipe(variant)):
            raise RuntimeError(f"{marker.parent} was trained with another recipe (profile or variant changed, or an "
                               "older runner); use another --output_dir or delete it")  # fmt: skip
        return info

    def _trained_under_another_name(self, variant: Variant) -> dict | None:
        """A finished run of the same recipe under another name (a sweep's candidate that is also the next sweep's,
        e.g. the guided recipe in the guidance-weight and best-recipe sweeps): its marker, copied to this variant's
        folder with `same_recipe_as`; its checkpoints stay where they are."""
        wanted = _unnamed(self._recipe(variant))
        for marker in sorted((self.out / "runs").glob("*/train.json")):
            info = json.loads(marker.read_text())
            if marker.parent.name != variant.name and "same_recipe_as" not in info \
                    and _unnamed(info.get("recipe")) == wanted:  # fmt: skip
                reused = {**info, "variant": variant.name, "recipe": self._recipe(variant),
                          "same_recipe_as": marker.parent.name}  # fmt: skip
                (self.out / "runs" / variant.name).mkdir(parents=True, exist_ok=True)
                results.write_json(self.out / "runs" / variant.name / "train.json", reused)
                print(f"[{variant.name}] trained already as {marker.parent.name} (same recipe): reused", flush=True)
                return reused
        return None

    def train(self, variant: Variant) -> dict:
        """Teacher, then one-step student distilled from it (stock lerobot-train), unless already trained.

        A finished stage (runs/<variant>/<stage>.json) is kept when a later one was interrupted.
        """
        if variant.is_peer:
            return self.train_peer(variant)
        if (info := self._trained(variant)) is not None:
            return info
        if (info := self._trained_under_another_name(variant)) is not None:
            return info
        ref = self.data.get(variant.dataset)
        episodes = ref.intact_episodes if variant.intact_only else (ref.good_episodes if variant.good_only else None)
        run_dir = self.out / "runs" / variant.name
        info = {"variant": variant.name, "recipe": self._recipe(variant), "dataset": str(ref.root),
                "episodes": episodes, "episodes_trained": len(episodes) if episodes else ref.num_episodes(),
                "stages": {}}  # fmt: skip
        teacher_path = None
        for stage in STAGES:
            stage_marker = run_dir / f"{stage}.json"
            if not stage_marker.exists():
                cmd = train_command(variant, self.profile, ref.repo_id, str(ref.root), str(run_dir / stage), stage,
                                    episodes, teacher_path)  # fmt: skip
                ran = self._train_stage(cmd, run_dir / stage, f"{variant.name}_{stage}", f"{variant.name} {stage}")
                results.write_json(stage_marker, {"steps": self.profile.steps(stage), **ran})
            info["stages"][stage] = json.loads(stage_marker.read_text())
            teacher_path = str(run_dir / stage / "checkpoints" / "last" / "pretrained_model")
        info["teacher_checkpoint"] = str(run_dir / "teacher" / "checkpoints" / "last" / "pretrained_model")
        info["checkpoint"] = teacher_path
        info["train_wall_s"] = sum(s["wall_s"] for s in info["stages"].values())
        results.write_json(run_dir / "train.json", info)
        return info

    def train_peer(self, variant: Variant = PEER) -> dict:
        """LeRobot's `diffusion` for the wall time its `budget_variant` (b_vanilla) took, teacher + student (its
        train.json).

        The budget is turned into steps by a short calibration run made just before it
        (`profile.peer_calibration_steps` steps, recorded in runs/<peer>/calibration.json):
        steps = (budget - start-up) x measured steps/s (`variants.peer_steps`), so the run keeps a complete cosine
        schedule; its actual wall time is recorded beside the budget.
        """
        if (info := self._trained(variant)) is not None:
            return info
        budget_variant = self.budget_variant(variant)
        budget_of = self._trained(budget_variant)
        if budget_of is None:
            raise RuntimeError(f"{variant.name} needs {budget_variant.name}'s training wall time: train it first")
        ref = self.data.get(variant.dataset)
        run_dir = self.out / "runs" / variant.name
        # Calibrated right before the training it sizes (also on a resume), so both run under the same load: a
        # calibration kept from a busier time under-trained the peer (25 of its 35 min).
        c_steps, trace = self.profile.peer_calibration_steps, []
        cmd = peer_command(self.profile, ref.repo_id, str(ref.root), str(run_dir / "calibration"), c_steps,
                           variant.seed)  # fmt: skip
        ran = self._train_stage(cmd, run_dir / "calibration", f"{variant.name}_calibration",
                                f"{variant.name} calibration", trace)  # fmt: skip
        rate = steps_per_second(trace, c_steps, ran["wall_s"])
        cal = {"steps": c_steps, "wall_s": ran["wall_s"], "steps_per_s": rate,
               "overhead_s": max(0.0, ran["wall_s"] - c_steps / rate), "command": ran["command"]}  # fmt: skip
        results.write_json(run_dir / "calibration.json", cal)
        shutil.rmtree(run_dir / "calibration", ignore_errors=True)  # only its timing is needed
        budget = budget_of["train_wall_s"]
        steps = peer_steps(budget, cal["wall_s"], cal["steps"], cal["steps_per_s"])
        capped = self.profile.peer_max_steps is not None and steps > self.profile.peer_max_steps
        steps = min(steps, self.profile.peer_max_steps) if capped else steps
        cmd = peer_command(self.profile, ref.repo_id, str(ref.root), str(run_dir / "train"), steps, variant.seed)
        ran = self._train_stage(cmd, run_dir / "train", f"{variant.name}_train", f"{variant.name} train")
        info = {"variant": variant.name, "recipe": self._recipe(variant), "dataset": str(ref.root),
                "episodes": None, "episodes_trained": ref.num_episodes(), "stages": {"train": {"steps": steps, **ran}},
                "checkpoint": str(run_dir / "train" / "checkpoints" / "last" / "pretrained_model"),
                "train_wall_s": ran["wall_s"],
                "budget": {"of": budget_variant.name, "budget_s": budget, "calibration_steps": cal["steps"],
                           "steps_per_s": cal["steps_per_s"], "overhead_s": cal["overhead_s"], "steps": steps,
                           "wall_s": ran["wall_s"], "sampler": self._peer_sampler(), "capped": capped}}  # fmt: skip
        results.write_json(run_dir / "train.json", info)
        return info

    def budget_variant(self, peer: Variant) -> Variant:
        """The variant whose teacher + student wall time is the peer's training budget."""
        return next(v for v in SETTING_B if v.name == PEER_BUDGET_OF)

    def _peer_sampler(self) -> str:
        p = self.profile.peer_policy
        return f"{p.get('noise_scheduler_type', 'DDPM')}, {p.get('num_inference_steps', 'all')} steps"

    # ----------------------------------------------------------------------------------- evaluation
    def evaluate(self, variant: Variant, decodings: tuple[int | None, ...] | None = None) -> None:
        """lerobot-eval of the variant's student with each of its N, or of `decodings` (and of its teacher with
        --eval_teacher); the report is rewritten after each. Latency is measured once, right after the evaluation."""
        info = self.train(variant)
        runs = [(n, False, info["checkpoint"]) for n in (decodings or variant.decodings)]
        if self.eval_teacher and not variant.is_peer:
            runs.append((1, True, info["teacher_checkpoint"]))
        for n, teacher, checkpoint in runs:
            name = run_name(variant.name, n, teacher) + self.suffix
            eval_dir = self.out / "evals" / name
            cmd = eval_command(checkpoint, self.profile, n, str(eval_dir), self.eval_seed)
            self._eval_once(cmd, eval_dir, f"{name}_eval", f"{name} eval")
            latency = eval_dir / "latency_ms.json"
            if not latency.exists():
                results.write_json(latency, results.chunk_latency_ms(checkpoint, None if variant.is_peer else n))
            row = self._row(variant, n, teacher)
            print(f"[{name}] avg_max_reward {row['avg_max_reward']:.3f} {row['avg_max_reward_ci95']}, "
                  f"pc_success {row['pc_success']:.1f} %", flush=True)  # fmt: skip
            self.report()

    def _row(self, variant: Variant, n: int | None, teacher: bool = False) -> dict | None:
        """The report row of one finished evaluation (None if it has not run)."""
        name = run_name(variant.name, n, teacher)
        eval_dir = self.out / "evals" / (name + self.suffix)
        info, latency = self._trained(variant), eval_dir / "latency_ms.json"
        if info is None or not latency.exists():  # written last: the evaluation is complete
            return None
        timing = json.loads((eval_dir / "wall_s.json").read_text()) if (eval_dir / "wall_s.json").exists() else {}
        stages = {"teacher": info["stages"]["teacher"]} if teacher else info["stages"]
        group = "peer" if variant.is_peer else ("ablation" if variant in ABLATIONS else "main")
        return {"run": name, "variant": variant.name, "group": group, "setting": variant.setting,
                "label": variant.label, "mode": variant.mode,
                "policy_stage": "peer" if variant.is_peer else ("teacher" if teacher else "student"),
                "decoding_n": n, **results.episode_metrics(eval_dir / "eval_info.json", self.eval_seed),
                "train_wall_s": sum(s["wall_s"] for s in stages.values()),
                "train_steps": {s: v["steps"] for s, v in stages.items()}, "eval_wall_s": timing.get("wall_s"),
                "final_losses": {s: v["final_losses"] for s, v in stages.items()},
                "latency_ms_per_chunk": json.loads(latency.read_text()),
                "episodes_trained": info["episodes_trained"],
                "checkpoint": info["teacher_checkpoint"] if teacher else info["checkpoint"],
                "eval_command": shell_line(eval_command(info["teacher_checkpoint"] if teacher else info["checkpoint"],
                                                        self.profile, n, str(eval_dir), self.eval_seed))}  # fmt: skip

    # --------------------------------------------------------------------------------------- report
    def _expected(self) -> list[tuple[Variant, int | None, bool]]:
        """(variant, N, teacher?) of every evaluation of the complete grid; setting (a)'s contrastive mode: the
        chosen one, else the one trained in this folder, else binary."""
        trained = [m for m in ("binary", "continuous") if (self.out / "runs" / f"a_{m}" / "train.json").exists()]
        best = self.best_mode or (trained or ["binary"])[0]
        return [(v, n, teacher) for v in all_variants(best) for n, teacher in
                [(n, False) for n in v.decodings] + ([(1, True)] if self.eval_teacher and not v.is_peer else [])]  # fmt: skip

    def has_teacher_evals(self) -> bool:
        """Whether a finished teacher evaluation of these seeds is on disk (the grid ran with `eval_teacher`)."""
        return any((self.out / "evals").glob(f"*_teacher{self.suffix}/latency_ms.json"))

    def rows(self) -> list[dict]:
        """Rows of every finished evaluation of the grid, in the grid's order."""
        return [r for v, n, t in self._expected() if (r := self._row(v, n, t)) is not None]

    def summary(self) -> dict:
        p, rows = self.profile, self.rows()
        total = len(self._expected())
        done = sum(1 for v, n, t in self._expected() if self._row(v, n, t) is not None)
        made = self.data.made()
        n_clean = made["clean"].num_episodes() if "clean" in made else None
        labels = {name: label_agreement(made[name], n_clean) for name in
                  ("mixed_annotated", "mixed_annotated_old", "bias_annotated") if name in made and n_clean}  # fmt: skip
        copies = {mixed: json.loads((made[c].root / "meta/corruption.json").read_text())["config"]
                  for mixed, c in MIXED_COPIES.items() if c in made}  # fmt: skip
        peer = self._trained(PEER) if (self.out / "runs" / PEER.name / "train.json").exists() else None
        floor_path = self.out / f"random_floor{self.suffix}.json"
        return {
            "profile": p.name, "profile_settings": results.profile_dict(p), "train_seed": TRAIN_SEED,
            "eval_seeds": [self.eval_seed, self.eval_seed + p.eval_episodes - 1], "eval_episodes": p.eval_episodes,
            "partial": done < total, "progress": {"done": done, "total": total},
            "data": {name: {"root": str(ref.root), "episodes": ref.num_episodes()} for name, ref in made.items()},
            "corrupted_copies": {"of_episodes": corrupted_subset(n_clean, self.data_seed) if n_clean else None,
                                 "noise": copies},
            "labels_vs_ground_truth": labels, "best_contrastive_mode": self.best_mode or results.best_contrastive_mode(rows),
            "best_mode_source": self.best_mode_source, "peer": peer["budget"] if peer else None,
            "random_floor": json.loads(floor_path.read_text()) if floor_path.exists() else None, "rows": rows,
        }  # fmt: skip

    def report(self) -> dict:
        """Rewrites results.json and comparison.{json,md,png} (output folder and `report_dirs`) from disk, with the
        command, commit, machine and date of the run that wrote them."""
        with self._report_lock:
            summary = {**machine_info(), **self.summary()}
            if summary["random_floor"] is None:  # before the floor job finished: reported once it has
                return summary
            results.write_json(self.out / f"results{self.suffix}.json", summary)
            results.write_report(summary, [self.out, *self.report_dirs], f"comparison{self.suffix}")
            return summary

    def _floor(self) -> None:
        floor = results.random_floor(self.profile.eval_episodes, self.eval_seed,
                                     self.out / f"random_floor{self.suffix}.json")  # fmt: skip
        print(f"[random policy] avg_max_reward {floor['avg_max_reward']:.3f} over {self.profile.eval_episodes} "
              "episodes", flush=True)  # fmt: skip
        self.report()

    # ------------------------------------------------------------------------------------------ grid
    def jobs(self, best_mode: str | None = None, only: set[str] | None = None) -> list[Job]:
        """The grid's jobs in priority order: b_vanilla first (the peer needs its wall time), the peer soon
        after it, the rest of setting (b), its ablations (old labels first: the labels' downstream check), then
        setting (a) last (its contrastive mode once (b)'s evaluations exist), so both worker slots stay busy.

        `only`: names of the variants to run; naming a_binary / a_continuous picks setting (a)'s mode; the peer
        brings b_vanilla's training (not its evaluation) along.
        """
        known = {v.name for v in (*all_variants("binary"), *setting_a("continuous"))}
        if only is not None and (unknown := set(only) - known):
            raise ValueError(f"unknown variants {sorted(unknown)}; known: {sorted(known)}")
        want = (lambda name: True) if only is None else only.__contains__
        named_a = sorted(n[2:] for n in (only or ()) if n.startswith("a_") and n != "a_vanilla")
        if best_mode or named_a:
            self.best_mode, self.best_mode_source = best_mode or named_a[0], "given (--best_mode or --only)"

        jobs = [Job("random floor", self._floor)]

        def chain(v: Variant, after: tuple[str, ...] = ()) -> list[Job]:
            return [Job(f"train {v.name}", lambda: self.train(v), after),
                    Job(f"eval {v.name}", lambda: self.evaluate(v), (f"train {v.name}",))]  # fmt: skip

        vanilla, *rest_b = SETTING_B
        if want(vanilla.name):
            jobs += chain(vanilla)
        elif want(PEER.name):
            jobs.append(Job(f"train {vanilla.name}", lambda: self.train(vanilla)))
        if want(PEER.name):
            jobs += chain(PEER, (f"train {vanilla.name}",))
        for v in rest_b:
            if want(v.name):
                jobs += chain(v)
        for v in ABLATIONS:
            if want(v.name):
                jobs += chain(v)
        a_vanilla = setting_a("binary")[0]
        if want(a_vanilla.name):
            jobs += chain(a_vanilla)
        if only is None or named_a:
            deps = tuple(f"eval {v.name}" for v in rest_b if v.mode != "off" and want(v.name) and not self.best_mode)
            best = Job("train a_best", lambda: self.train(self._a_best()), deps)
            jobs += [best, Job("eval a_best", lambda: self.evaluate(self._a_best()), ("train a_best",))]
        return jobs

    def _a_best(self) -> Variant:
        if self.best_mode is None:
            self.best_mode = results.best_contrastive_mode(self.rows())
        return setting_a(self.best_mode)[1]

    def run_grid(self, best_mode: str | None = None, only: set[str] | None = None) -> dict:
        """Runs the grid's jobs on `workers` threads and returns the final summary (also written to disk)."""
        return self.run_jobs(self.jobs(best_mode, only))

    def run_jobs(self, jobs: list[Job]) -> dict:
        """Runs `jobs` on `workers` threads after checking the expected variants' folders; final summary."""
        for variant in {v.name: v for v, _, _ in self._expected()}.values():
            self._trained(variant)  # a stale output folder fails here, before anything runs
        self.out.mkdir(parents=True, exist_ok=True)
        print(f"[grid] {len(jobs)} jobs on {self.workers} workers: {', '.join(j.name for j in jobs)}", flush=True)
        try:
            run_jobs(jobs, self.workers)
        except BaseException:
            self.stop()
            raise
        finally:
            self.report()
        return self.summary()
