"""The main job's result file (benchmarking/main_job.py): stage timings and lerobot-eval's score in one JSON."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_contrastive_harness.benchmarking import main_job, render
from tests.processes import check_run

REPO = Path(__file__).resolve().parents[1]


def test_report_reads_stage_times_and_the_eval_result(tmp_path, capsys):
    timings = tmp_path / "stage_times.txt"
    timings.write_text("setup 95 ran\nimport 0 skipped\nannotate 41 ran\nteacher 402 ran\neval 88 ran\n")
    info = tmp_path / "eval_info.json"
    info.write_text(json.dumps({"overall": {"avg_max_reward": 0.8125, "pc_success": 4.0, "n_episodes": 50}}))
    out = tmp_path / "main_job.json"
    main_job.main([str(timings), str(info), "4", "8", str(out), "seed=1001", "distill_flags=--a=1 --b=2"])
    payload = json.loads(out.read_text())
    assert payload["stages"] == {"setup_s": 95.0, "import_s": 0.0, "annotate_s": 41.0, "teacher_s": 402.0,
                                 "eval_s": 88.0}  # fmt: skip
    assert payload["wall_s"] == pytest.approx(626.0) and payload["skipped"] == ["import"]
    assert payload["result"] == {"avg_max_reward": 0.8125, "pc_success": 4.0, "n_episodes": 50, "num_candidates": 4,
                                 "n_action_steps": 8}  # fmt: skip
    assert payload["recipe"] == {"seed": 1001, "distill_flags": "--a=1 --b=2"}
    assert payload["command"] == "bash scripts/main.sh" and {"commit", "machine", "date"} <= set(payload)
    assert "avg_max_reward 0.812 (10.4 min;" in capsys.readouterr().out
    # The README's renderer reads exactly this schema.
    assert "**10.4 min** in all" in render.main_job(payload)
    assert "(50 episodes, N = 4, 8 actions per chunk)." in render.main_job(payload)


def test_a_recipe_item_without_a_value_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="KEY=VALUE"):
        main_job.main([str(tmp_path / "t"), str(tmp_path / "i"), "1", "4", str(tmp_path / "o"), "seed"])


def test_a_malformed_timings_line_is_an_error(tmp_path):
    timings = tmp_path / "stage_times.txt"
    timings.write_text("teacher 402\n")
    with pytest.raises(ValueError):
        main_job.read_timings(timings)


def test_fresh_clone_runs_are_collected_once_each_with_their_own_machine(tmp_path):
    info = tmp_path / "eval_info.json"
    timings = tmp_path / "stage_times.txt"
    timings.write_text("setup 60 ran\nteacher 300 ran\n")
    files = []
    for seed, reward in ((1000, 0.81), (1001, 0.79)):
        info.write_text(json.dumps({"overall": {"avg_max_reward": reward, "pc_success": 6.0, "n_episodes": 50}}))
        files.append(tmp_path / f"main_job_{seed}.json")
        main_job.main([str(timings), str(info), "1", "4", str(files[-1]), f"seed={seed}", "teacher_seed=1000"])
    other = json.loads(files[1].read_text()) | {"machine": "x86_64, 2 logical CPUs, Another CPU"}
    files[1].write_text(json.dumps(other))
    out = tmp_path / "results"
    command = [sys.executable, str(REPO / "benchmarks" / "main_job_runs.py"), f"--out={out}", "--add"]
    check_run([*command, str(files[0])], 60, cwd=REPO)
    check_run([*command, *map(str, files)], 60, cwd=REPO)  # the first run again: kept once
    payload = json.loads((out / "main_job_runs.json").read_text())
    assert [r["recipe"]["seed"] for r in payload["runs"]] == [1000, 1001]
    text = render.main_job_runs(payload)
    assert "2 runs: avg_max_reward **0.790-0.810** (mean 0.800), 6.0-6.0 min in all." in text
    assert "2 logical CPUs, Another CPU | 1001 | 1000 | 6.0 | 0.790 | 6 % |" in text
    refused = subprocess.run([*command, str(timings)], capture_output=True, text=True, cwd=REPO)
    assert refused.returncode != 0 and "stage_times.txt" in refused.stderr
