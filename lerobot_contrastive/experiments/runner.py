"""Runs the comparison grid: console-script subprocesses with progress lines, resumable by marker files.

Layout under the output folder: `data/` (datasets), `logs/` (one log per command), `runs/<variant>/<stage>/`
(lerobot-train output dirs), `runs/<variant>/train.json` (marker: the variant is trained), `evals/<variant>_N<n>/`
(lerobot-eval output dirs; `eval_info.json` is the marker), `results.json` (everything measured so far).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from lerobot_contrastive.experiments import results
from lerobot_contrastive.experiments.datasets import (
    DatasetRef,
    corrupted_subset,
    label_agreement,
    prepare_datasets,
)
from lerobot_contrastive.experiments.variants import (
    EVAL_SEED,
    SETTING_B,
    TRAIN_SEED,
    Profile,
    Variant,
    eval_command,
    setting_a,
    train_command,
)

_TQDM = re.compile(r"(\d+)/(\d+) \[")
_LOG_LINE = re.compile(r"\bstep:\S+ .*")
PROGRESS_EVERY_S = 30.0


def _bin(name: str) -> str:
    """A console script of this environment (next to the running python), else from PATH."""
    local = Path(sys.executable).with_name(name)
    return str(local) if local.exists() else name


def shell_line(cmd: list[str]) -> str:
    return " ".join(shlex.quote(arg) for arg in cmd)


@dataclass
class Clock:
    """Measured seconds per optimizer step (per stage) and per evaluation, for the grid's eta."""

    step_s: dict[str, float] = field(default_factory=dict)
    eval_s: float | None = None
    # Fallbacks before anything is measured: distill steps cost ~4x a teacher step.
    default_step_s: float = 0.5

    def remaining(self, teacher_steps: int, distill_steps: int, evals: int) -> float:
        teacher = self.step_s.get("teacher", self.default_step_s)
        distill = self.step_s.get("distill", 4 * teacher)
        return teacher_steps * teacher + distill_steps * distill + evals * (self.eval_s or 120.0)


def _fmt(seconds: float) -> str:
    return f"{int(seconds // 60)}m{int(seconds % 60):02d}s"


class GridRunner:
    """Trains and evaluates every variant of a profile; finished work is found on disk and skipped."""

    def __init__(self, profile: Profile, output_dir: Path, zarr_path: Path | None = None,
                 simulate: tuple[int, int] | None = None, data_seed: int = 0):  # fmt: skip
        self.profile = profile
        self.out = Path(output_dir).resolve()
        self.zarr_path, self.simulate, self.data_seed = zarr_path, simulate, data_seed
        self.clock = Clock()
        self.pending: dict[str, int] = {}
        # One OpenMP thread per process: on a loaded 2-core machine two spinning threads made a training step
        # ~30x slower (8 s instead of 0.25 s); the data-loader worker uses the other core.
        self.env = {"OMP_NUM_THREADS": "1", **os.environ, "HF_HUB_OFFLINE": "1"}

    # --------------------------------------------------------------------------------- subprocesses
    def run(self, cmd: list[str], log_name: str | None = None, label: str = "") -> float:
        """Runs a console script, logging its output; prints progress lines. Returns its wall time (s)."""
        cmd = [_bin(cmd[0]), *cmd[1:]]
        logs = self.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        log_path = logs / f"{log_name or Path(cmd[0]).name}.log"
        print(f"[{label or Path(cmd[0]).name}] $ {shell_line(cmd)}", flush=True)
        start = last = time.perf_counter()
        with open(log_path, "w") as log:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=self.env, bufsize=0)
            buffer = b""
            while chunk := proc.stdout.read(4096):
                log.write(chunk.decode(errors="replace"))
                buffer = (buffer + chunk)[-8192:]
                now = time.perf_counter()
                if label and now - last >= PROGRESS_EVERY_S:
                    last = now
                    self._progress(label, buffer.decode(errors="replace"), now - start)
            rc = proc.wait()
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
        eta = (total - done) * rate
        grid = self.clock.remaining(**self.pending) - done * rate if self.pending else 0.0
        print(f"[{label}] {done}/{total}, {rate:.2f} s/it, eta {_fmt(eta)} (grid eta ~{_fmt(max(grid, eta))})",
              flush=True)  # fmt: skip

    # -------------------------------------------------------------------------------- shared steps
    def _train_stage(self, cmd: list[str], stage_dir: Path, log_name: str, label: str) -> dict:
        """Runs one lerobot-train command into `stage_dir` (cleared first): wall time, final losses, command."""
        shutil.rmtree(stage_dir, ignore_errors=True)  # an interrupted stage restarts from scratch
        wall = self.run(cmd, log_name, label=label)
        log = (self.out / "logs" / f"{log_name}.log").read_text()
        return {"wall_s": wall, "final_losses": results.final_losses(log), "command": shell_line(cmd)}

    def _eval_once(self, cmd: list[str], eval_dir: Path, log_name: str, label: str) -> tuple[Path, float | None, bool]:
        """Runs a lerobot-eval command into `eval_dir` unless its eval_info.json exists.

        Returns the eval_info.json path, the run's wall time (None if it was evaluated without a timing file)
        and whether it ran now.
        """
        info_path, timing = eval_dir / "eval_info.json", eval_dir / "wall_s.json"
        ran = not info_path.exists()
        if ran:
            shutil.rmtree(eval_dir, ignore_errors=True)
            seconds = self.run(cmd, log_name, label=label)
            timing.write_text(json.dumps({"wall_s": seconds}))
        wall = json.loads(timing.read_text())["wall_s"] if timing.exists() else None
        return info_path, wall, ran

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
            marker.write_text(json.dumps(info, indent=2))
        return json.loads(marker.read_text())

    def evaluate_once(self, name: str, checkpoint: str, num_candidates: int, extra: list[str] = ()) -> dict:
        """One lerobot-eval into evals/<name> on the grid's env seeds, unless done: per-episode metrics."""
        eval_dir = self.out / "evals" / name
        cmd = eval_command(checkpoint, self.profile, num_candidates, str(eval_dir)) + list(extra)
        info_path, wall, _ = self._eval_once(cmd, eval_dir, f"{name}_eval", f"{name} eval")
        metrics = results.episode_metrics(info_path, EVAL_SEED)
        return {**metrics, "eval_wall_s": wall, "eval_command": shell_line(cmd)}

    # ------------------------------------------------------------------------------------- training
    def train(self, variant: Variant, data: dict[str, DatasetRef]) -> dict:
        """Trains a variant (teacher, then distill if the profile has distill steps) unless already trained."""
        run_dir = self.out / "runs" / variant.name
        marker = run_dir / "train.json"
        if marker.exists():
            for stage in ("teacher", "distill"):
                self.pending[f"{stage}_steps"] = max(
                    0, self.pending.get(f"{stage}_steps", 0) - self.profile.steps(stage)
                )
            return json.loads(marker.read_text())
        ref = data[variant.dataset]
        episodes = ref.good_episodes if variant.good_only else None
        stages = [("teacher", None)]
        teacher_ckpt = run_dir / "teacher" / "checkpoints" / "last" / "pretrained_model"
        if self.profile.distill_steps > 0:
            stages.append(("distill", str(teacher_ckpt)))
        info = {"variant": variant.name, "dataset": str(ref.root), "episodes": episodes, "stages": {}}
        for stage, teacher_path in stages:
            stage_dir = run_dir / stage
            cmd = train_command(variant, self.profile, ref.repo_id, str(ref.root), str(stage_dir), stage,
                                episodes, teacher_path)  # fmt: skip
            ran = self._train_stage(cmd, stage_dir, f"{variant.name}_{stage}", f"{variant.name} {stage}")
            steps = self.profile.steps(stage)
            self.clock.step_s[stage] = ran["wall_s"] / steps
            self.pending[f"{stage}_steps"] = max(0, self.pending.get(f"{stage}_steps", 0) - steps)
            info["stages"][stage] = {"steps": steps, **ran}
        info["checkpoint"] = str(run_dir / stages[-1][0] / "checkpoints" / "last" / "pretrained_model")
        info["train_wall_s"] = sum(s["wall_s"] for s in info["stages"].values())
        marker.write_text(json.dumps(info, indent=2))
        return info

    # ----------------------------------------------------------------------------------- evaluation
    def evaluate(self, variant: Variant, checkpoint: str, n: int) -> dict:
        """lerobot-eval of a checkpoint with N candidates; the eval_info.json it writes is the marker."""
        eval_dir = self.out / "evals" / f"{variant.name}_N{n}"
        cmd = eval_command(checkpoint, self.profile, n, str(eval_dir))
        print(f"[{variant.name} N={n}] evaluate this checkpoint with:\n  {shell_line(cmd)}", flush=True)
        info_path, wall, ran = self._eval_once(cmd, eval_dir, f"{variant.name}_N{n}_eval",
                                               f"{variant.name} eval N={n}")  # fmt: skip
        if ran:
            self.clock.eval_s = wall
        self.pending["evals"] = max(0, self.pending.get("evals", 0) - 1)
        return {"eval_info": str(info_path), "eval_wall_s": wall, "eval_command": shell_line(cmd)}

    # ------------------------------------------------------------------------------------------ grid
    def run_grid(self, best_mode: str | None = None, only: set[str] | None = None) -> dict:
        """Setting (b), then setting (a) with the best contrastive mode of (b) (or `best_mode`); writes results.json.

        `only`: names of the variants to run (e.g. {"b_binary"}); setting (a) then runs only when listed.
        """
        p = self.profile
        setting_b = tuple(v for v in SETTING_B if only is None or v.name in only)
        n_variants = len(setting_b) + 2
        n_evals = sum(len(v.decodings) for v in setting_b) + 3
        self.pending = {"teacher_steps": n_variants * p.teacher_steps, "distill_steps": n_variants * p.distill_steps,
                        "evals": n_evals}  # fmt: skip
        data = prepare_datasets(self.out / "data", self.run, self.zarr_path, self.simulate, self.data_seed)
        floor = results.random_floor(p.eval_episodes, EVAL_SEED, self.out / "random_floor.json")
        print(
            f"[random policy] avg_max_reward {floor['avg_max_reward']:.3f} over {p.eval_episodes} episodes", flush=True
        )
        rows = self._run_variants(setting_b, data)
        best = best_mode or results.best_contrastive_mode(rows)
        rows += self._run_variants(tuple(v for v in setting_a(best) if only is None or v.name in only), data)
        summary = {
            "profile": p.name, "profile_settings": results.profile_dict(p), "train_seed": TRAIN_SEED,
            "eval_seeds": [EVAL_SEED, EVAL_SEED + p.eval_episodes - 1], "eval_episodes": p.eval_episodes,
            "data": {name: {"root": str(ref.root), "episodes": ref.num_episodes()} for name, ref in data.items()},
            "corrupted_copies": {"of_episodes": corrupted_subset(data["clean"].num_episodes(), self.data_seed),
                                 "appended_as": [data["clean"].num_episodes(), data["mixed"].num_episodes() - 1],
                                 "noise": json.loads((data["copies"].root / "meta/corruption.json").read_text())["config"]},
            "labels_vs_ground_truth": label_agreement(data), "best_contrastive_mode": best,
            "best_mode_source": "given (--best_mode)" if best_mode else "best of setting (b) at the largest N",
            "random_floor": floor, "rows": rows,
        }  # fmt: skip
        (self.out / "results.json").write_text(json.dumps(summary, indent=2))
        return summary

    def _run_variants(self, variants: tuple[Variant, ...], data: dict[str, DatasetRef]) -> list[dict]:
        rows = []
        for variant in variants:
            info = self.train(variant, data)
            for n in variant.decodings:
                ev = self.evaluate(variant, info["checkpoint"], n)
                row = {"setting": variant.setting, "variant": variant.name, "label": variant.label,
                       "mode": variant.mode, "decoding_n": n, **results.episode_metrics(ev["eval_info"], EVAL_SEED),
                       "train_wall_s": info["train_wall_s"], "eval_wall_s": ev["eval_wall_s"],
                       "final_losses": {s: v["final_losses"] for s, v in info["stages"].items()},
                       "latency_ms_per_chunk": results.chunk_latency_ms(info["checkpoint"], n),
                       "episodes_trained": len(info["episodes"]) if info["episodes"] else data[variant.dataset]
                       .num_episodes(), "checkpoint": info["checkpoint"], "eval_command": ev["eval_command"]}  # fmt: skip
                print(f"[{variant.name} N={n}] avg_max_reward {row['avg_max_reward']:.3f} "
                      f"{row['avg_max_reward_ci95']}, pc_success {row['pc_success']:.1f} %", flush=True)  # fmt: skip
                rows.append(row)
        return rows
