"""The main job's result file (benchmarking/main_job.py): stage timings and lerobot-eval's score in one JSON."""

import json

import pytest

from lerobot_contrastive_harness.benchmarking import main_job, render


def test_report_reads_stage_times_and_the_eval_result(tmp_path, capsys):
    timings = tmp_path / "stage_times.txt"
    timings.write_text("setup 95 ran\nimport 0 skipped\nannotate 41 ran\nteacher 402 ran\neval 88 ran\n")
    info = tmp_path / "eval_info.json"
    info.write_text(json.dumps({"overall": {"avg_max_reward": 0.8125, "pc_success": 4.0, "n_episodes": 50}}))
    out = tmp_path / "main_job.json"
    main_job.main([str(timings), str(info), "4", "8", str(out)])
    payload = json.loads(out.read_text())
    assert payload["stages"] == {"setup_s": 95.0, "import_s": 0.0, "annotate_s": 41.0, "teacher_s": 402.0,
                                 "eval_s": 88.0}  # fmt: skip
    assert payload["wall_s"] == pytest.approx(626.0) and payload["skipped"] == ["import"]
    assert payload["result"] == {"avg_max_reward": 0.8125, "pc_success": 4.0, "n_episodes": 50, "num_candidates": 4,
                                 "n_action_steps": 8}  # fmt: skip
    assert payload["command"] == "bash scripts/main.sh" and {"commit", "machine", "date"} <= set(payload)
    assert "avg_max_reward 0.812 (10.4 min;" in capsys.readouterr().out
    # The README's renderer reads exactly this schema.
    assert "**10.4 min** in all" in render.main_job(payload)
    assert "(50 episodes, N = 4, 8 actions per chunk)." in render.main_job(payload)


def test_a_malformed_timings_line_is_an_error(tmp_path):
    timings = tmp_path / "stage_times.txt"
    timings.write_text("teacher 402\n")
    with pytest.raises(ValueError):
        main_job.read_timings(timings)
