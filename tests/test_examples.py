"""The README's main job (examples/pusht_end_to_end.sh) end to end on the real demos, with a tiny budget."""

import json
import os
import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from tests.processes import run_command

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "pusht_end_to_end.sh"
PRINTED = re.compile(r"Push-T, (\d+) episodes: pc_success ([\d.]+) %, avg_max_reward ([\d.]+)")


def test_end_to_end_example_imports_annotates_trains_evaluates_and_prints(pusht_zarr, tmp_path, script_server):
    env = os.environ | {
        # The console scripts as forks of one process that imported them (tests/conftest.py's script_server).
        "PATH": f"{script_server.bin}:{Path(sys.executable).parent}:{os.environ['PATH']}",
        "ZARR": str(pusht_zarr), "OUT": str(tmp_path / "out"), "TEACHER_STEPS": "2", "DISTILL_STEPS": "2",
        "EVAL_EPISODES": "2", "CANDIDATES": "4", "ACTION_STEPS": "2", "SEED": "7", "TEACHER_SEED": "8",
        # Extra flags of each stage; the distillation's overrides the example's own --policy.ema_decay=0.9.
        "TEACHER_FLAGS": "--policy.optimizer_lr=5e-4 --log_freq=1", "DISTILL_FLAGS": "--policy.ema_decay=0.5",
    }  # fmt: skip
    proc = run_command(["bash", str(EXAMPLE)], 1200, env=env)  # a hang, not a busy machine
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    out = tmp_path / "out"
    # The printed line is lerobot-eval's result: 2 episodes, the mean of their max rewards.
    (printed,) = PRINTED.findall(proc.stdout)
    info = json.loads((out / "eval/eval_info.json").read_text())
    (task,) = info["per_task"]
    rewards, successes = task["metrics"]["max_rewards"], task["metrics"]["successes"]
    assert int(printed[0]) == info["overall"]["n_episodes"] == len(rewards) == 2
    assert float(printed[2]) == pytest.approx(np.mean(rewards), abs=5e-4)
    assert float(printed[1]) == pytest.approx(100 * np.mean(successes), abs=0.05)
    job = json.loads((out / "main_job.json").read_text())  # the result file the README's numbers come from
    assert job["result"] == {"avg_max_reward": info["overall"]["avg_max_reward"], "pc_success": info["overall"][
        "pc_success"], "n_episodes": 2, "num_candidates": 4, "n_action_steps": 2}  # fmt: skip
    assert list(job["stages"]) == ["import_s", "annotate_s", "teacher_s", "distill_s", "eval_s"] and not job["skipped"]
    assert job["wall_s"] == pytest.approx(sum(job["stages"].values()), abs=0.1)
    # All 206 demos imported and labelled; the good list is the label-1 rows of the quality table.
    table = pd.read_parquet(out / "data/pusht_annotated/meta/quality/episodes.parquet")
    assert sorted(table["episode_index"]) == list(range(206)) and set(table["label"]) <= {0, 1}
    good = json.loads((out / "data/pusht_annotated/meta/quality/good_episodes.json").read_text())
    assert good == table.loc[table["label"] == 1, "episode_index"].tolist() and 0 < len(good) < 206
    # Teacher, then a student distilled from that teacher, each for the 2 steps asked, in the example's mode.
    checkpoints = {stage: out / stage / "checkpoints/last/pretrained_model" for stage in ("teacher", "distill")}
    configs = {stage: json.loads((path / "train_config.json").read_text()) for stage, path in checkpoints.items()}
    for stage, config in configs.items():
        assert config["steps"] == 2 and config["policy"]["stage"] == stage
        assert config["policy"]["contrastive"]["mode"] == "binary" and config["policy"]["n_action_steps"] == 2
        assert (checkpoints[stage] / "model.safetensors").exists()
    assert (configs["teacher"]["seed"], configs["distill"]["seed"]) == (8, 7)
    assert (configs["teacher"]["policy"]["optimizer_lr"], configs["teacher"]["log_freq"]) == (5e-4, 1)
    assert (configs["distill"]["policy"]["optimizer_lr"], configs["distill"]["log_freq"]) == (1e-3, 100)
    assert (configs["teacher"]["policy"]["ema_decay"], configs["distill"]["policy"]["ema_decay"]) == (0.999, 0.5)
    assert "'use_async_envs': False" in proc.stderr  # the 50 envs step in lerobot-eval's process
    assert Path(configs["distill"]["policy"]["teacher_path"]) == checkpoints["teacher"]
    # A rerun skips the finished stages and evaluates again: the same seeds give the same result.
    rerun = run_command(["bash", str(EXAMPLE)], 1200, env=env | {"EVAL": str(out / "eval_again")})
    assert rerun.returncode == 0, rerun.stdout[-3000:] + rerun.stderr[-3000:]
    assert "Start offline training" not in rerun.stdout + rerun.stderr
    assert PRINTED.findall(rerun.stdout) == [printed] and (out / "eval_again" / "eval_info.json").exists()
    again = json.loads((out / "main_job.json").read_text())
    assert again["skipped"] == ["import", "annotate", "teacher", "distill"] and again["result"] == job["result"]
    # Another run folder reuses the demos and the teacher (as benchmarks/main_job_dev.py does) and evaluates the
    # teacher itself (DISTILL_STEPS=0) on one episode of other env seeds: nothing is imported or trained. 8 actions
    # per chunk: a quarter of the teacher's chunks (4 Heun steps each) over the episode's 300 steps.
    other = tmp_path / "other"
    reuse = run_command(["bash", str(EXAMPLE)], 1200, env=env | {
        "OUT": str(other), "DATA": str(out / "data"), "TEACHER": str(out / "teacher"), "DISTILL_STEPS": "0",
        "EVAL_SEED": "5000", "EVAL_EPISODES": "1", "ACTION_STEPS": "8"})  # fmt: skip
    assert reuse.returncode == 0, reuse.stdout[-3000:] + reuse.stderr[-3000:]
    assert "Start offline training" not in reuse.stdout + reuse.stderr and "'seed': 5000" in reuse.stderr
    assert sorted(p.name for p in other.iterdir()) == ["eval", "main_job.json", "stage_times.txt"]
    result = json.loads((other / "main_job.json").read_text())["result"]
    assert (result["n_episodes"], result["n_action_steps"]) == (1, 8)
