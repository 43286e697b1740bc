"""CPU of LeRobot's data loading against the training it feeds, through stock `lerobot-train`.

Runs the grid's `cpu`-profile stages (the main job's recipe: binary teacher, then its distillation) for a few
steps on an annotated Push-T dataset with LeRobot's own dataset reader and with this package's cached-column
reader (`LEROBOT_CONTRASTIVE_FAST_READER=0|1`), `--num_workers` 0 and 1, interleaved round-robin so background load
hits every configuration alike. For each run it samples, with psutil, the CPU seconds of the training process and
of its DataLoader workers, and takes both CPU and wall time between lerobot-train's first and last step log lines
(steady state: start-up, the first batches and checkpointing excluded).

Run: ``.venv/bin/python benchmarks/loader_cpu.py --dataset_root=<annotated dataset> [--steps 60 --rounds 2]``
(the dataset: ``lerobot-contrastive-annotate`` output of the 206 imported demos, see README "Data"). Writes
``loader_cpu.json`` / ``loader_cpu.md`` in ``--out``.
"""

import argparse
import dataclasses
import os
import re
import statistics
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import psutil

from lerobot_contrastive_harness.benchmarking.results import markdown_table, write_results
from lerobot_contrastive_harness.experiments.variants import PROFILES, Variant, train_command

OUT = Path(__file__).resolve().parent / "results"
BINARY = Variant("main", "b", "binary teacher", mode="binary")
READERS = {"stock": "0", "fast": "1"}
_STEP_LOG = re.compile(r"step:(\d+)\S* .*?updt_s:([\d.]+) data_s:([\d.]+)")


def _sample_cpu(proc: psutil.Process, totals: dict[int, float], stop: threading.Event) -> None:
    """Keeps the latest CPU seconds (user + system) of the process and each of its descendants."""
    while not stop.is_set():
        try:
            for p in [proc, *proc.children(recursive=True)]:
                times = p.cpu_times()
                totals[p.pid] = times.user + times.system
        except psutil.NoSuchProcess:
            pass
        stop.wait(0.2)


def run_stage(cmd: list[str], reader: str, threads: int) -> dict:
    """One lerobot-train run: CPU seconds of the trainer and of its loader workers, step timings from its log."""
    env = {**os.environ, "LEROBOT_CONTRASTIVE_FAST_READER": READERS[reader], "OMP_NUM_THREADS": str(threads),
           "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}  # fmt: skip
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    totals: dict[int, float] = {}
    stop = threading.Event()
    sampler = threading.Thread(target=_sample_cpu, args=(psutil.Process(proc.pid), totals, stop), daemon=True)
    sampler.start()
    log, stamps = [], []
    for line in proc.stdout:
        log.append(line)
        if match := _STEP_LOG.search(line):
            trainer = totals.get(proc.pid, 0.0)
            loader = sum(v for pid, v in totals.items() if pid != proc.pid)
            stamps.append((time.perf_counter(), int(match[1]), float(match[2]), float(match[3]), trainer, loader))
    proc.wait()
    stop.set()
    sampler.join()
    if proc.returncode != 0 or len(stamps) < 2:
        raise RuntimeError(f"lerobot-train failed ({proc.returncode}):\n{''.join(log[-30:])}")
    (t0, s0, _, _, c0, l0), (t1, s1, updt, data, c1, l1) = stamps[0], stamps[-1]
    return {"wall_s": time.perf_counter() - start, "steady_steps": s1 - s0, "trainer_cpu_s": c1 - c0,
            "loader_cpu_s": l1 - l0, "s_per_step": (t1 - t0) / (s1 - s0), "updt_s": updt, "data_s": data}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset_root", required=True)
    parser.add_argument("--repo_id", default="local/pusht_annotated")
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2, help="OMP threads of lerobot-train (the main job's 2)")
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()

    log_freq = max(1, args.steps // 5)
    runs: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        # A teacher checkpoint for the distill stage (its weights do not change the cost of a step).
        profile = dataclasses.replace(PROFILES["cpu"], teacher_steps=args.steps, distill_steps=args.steps,
                                      num_workers=0, log_freq=log_freq)  # fmt: skip
        teacher_dir = f"{tmp}/teacher"
        checkpoint_profile = dataclasses.replace(profile, teacher_steps=2)
        subprocess.run(train_command(BINARY, checkpoint_profile, args.repo_id, args.dataset_root, teacher_dir,
                                     "teacher"), check=True, capture_output=True,
                       env={**os.environ, "HF_HUB_OFFLINE": "1"})  # fmt: skip
        teacher = f"{teacher_dir}/checkpoints/last/pretrained_model"
        for round_ in range(args.rounds):
            for stage in ("teacher", "distill"):
                for workers in args.workers:
                    for reader in READERS:
                        name = f"{stage}, num_workers={workers}, {reader} reader"
                        run_profile = dataclasses.replace(profile, num_workers=workers)
                        cmd = train_command(BINARY, run_profile, args.repo_id, args.dataset_root,
                                            f"{tmp}/{round_}_{stage}_{workers}_{reader}", stage,
                                            teacher_path=teacher if stage == "distill" else None)  # fmt: skip
                        runs.setdefault(name, []).append(run_stage(cmd, reader, args.threads))
                        print(name, runs[name][-1], flush=True)

    batch = PROFILES["cpu"].batch_size
    rows, summary = [], {}
    for name, results in runs.items():
        med = {key: statistics.median(r[key] for r in results) for key in results[0]}
        summary[name] = med | {"samples_per_s": batch / med["s_per_step"],
                               "loader_share": med["loader_cpu_s"] / med["trainer_cpu_s"]}  # fmt: skip
        s = summary[name]
        rows.append([name, f"{s['s_per_step']:.3f}", f"{s['samples_per_s']:.0f}", f"{s['data_s']:.3f}",
                     f"{s['trainer_cpu_s'] / s['steady_steps']:.3f}", f"{s['loader_cpu_s'] / s['steady_steps']:.3f}",
                     f"{100 * s['loader_share']:.0f} %"])  # fmt: skip
    headers = ["stage, loader", "s / step", "samples / s", "data_s (last log)", "trainer CPU-s / step",
               "workers' CPU-s / step", "workers / trainer CPU"]  # fmt: skip
    note = (f"{args.steps} steps per run, batch {batch}, {args.threads} OMP threads, medians of {args.rounds} "
            "interleaved rounds; times and CPU seconds between the first and last step log lines (steady state).")  # fmt: skip
    write_results(args.out, "loader_cpu", {"steps": args.steps, "rounds": args.rounds, "runs": runs,
                                           "summary": summary}, "Data loading CPU through lerobot-train",
                  markdown_table(headers, rows), note)  # fmt: skip


if __name__ == "__main__":
    main()
