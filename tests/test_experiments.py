"""The Push-T comparison runner: statistics, parsing, commands, and the micro profile end to end.

The end-to-end test uses scripted gym-pusht episodes (never skips) and runs the real console scripts:
dataset tools, lerobot-train (teacher + distill), lerobot-eval with N = 1 and N = 16, then a resumed rerun.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from lerobot_contrastive.experiments import results
from lerobot_contrastive.experiments.datasets import corrupted_subset
from lerobot_contrastive.experiments.variants import (
    EVAL_SEED,
    PROFILES,
    SETTING_B,
    eval_command,
    setting_a,
    train_command,
)

from .conftest import REPO_ROOT


def test_mean_ci95_matches_t_interval():
    mean, (lo, hi) = results.mean_ci95([0.0, 1.0, 0.5, 0.5])
    assert mean == 0.5
    # t(0.975, 3) = 3.182, sem = std(ddof=1) / 2 = 0.2041
    assert hi - mean == pytest.approx(3.1824 * 0.20412, rel=1e-3)
    assert lo == pytest.approx(1 - hi)


def test_success_ci95_wilson():
    pct, (lo, hi) = results.success_ci95([True] * 5 + [False] * 5)
    assert pct == 50.0
    assert lo == pytest.approx(23.66, abs=0.01) and hi == pytest.approx(76.34, abs=0.01)


def test_episode_metrics_reads_lerobot_eval_output(tmp_path):
    info = {"per_task": [{"task_group": "pusht", "task_id": 0, "metrics": {
        "max_rewards": [0.2, 1.0, 0.6], "successes": [False, True, False], "sum_rewards": [1, 2, 3],
        "video_paths": []}}]}  # fmt: skip
    path = tmp_path / "eval_info.json"
    path.write_text(json.dumps(info))
    m = results.episode_metrics(path, EVAL_SEED)
    assert m["avg_max_reward"] == pytest.approx(0.6)
    assert m["pc_success"] == pytest.approx(100 / 3)
    assert m["n_episodes"] == 3 and m["seeds"] == [EVAL_SEED, EVAL_SEED + 2]


def test_final_losses_from_train_log():
    log = (
        "INFO ot_train.py:641 step:100 smpl:6K ep:50 epch:0.25 loss:2.000 grdn:1.0 lr:1.0e-03 dsm_loss:1.500\n"
        "INFO ot_train.py:641 step:200 smpl:13K ep:99 epch:0.50 loss:1.250 grdn:0.9 lr:1.0e-03 updt_s:0.2 "
        "data_s:0.01 dsm_loss:0.750 critic_loss:0.500 critic_accuracy:0.875\n"
    )
    assert results.final_losses(log) == {
        "loss": 1.25, "dsm_loss": 0.75, "critic_loss": 0.5, "critic_accuracy": 0.875
    }  # fmt: skip


def test_corrupted_subset_is_a_seeded_third():
    subset = corrupted_subset(206, seed=0)
    assert len(subset) == 69 and subset == sorted(set(subset)) and subset == corrupted_subset(206, seed=0)
    assert subset != corrupted_subset(206, seed=1)


def test_commands_share_seed_budget_and_eval_seeds():
    profile = PROFILES["cpu"]
    cmds = [train_command(v, profile, "r", "root", "out", "teacher") for v in SETTING_B + setting_a("binary")]
    for cmd in cmds:
        assert f"--steps={profile.teacher_steps}" in cmd and "--seed=1000" in cmd
    # `off`, the default, is not passed.
    assert not any("contrastive.mode=off" in arg for arg in cmds[0])
    assert "--policy.contrastive.mode=binary" in cmds[2]
    good = train_command(SETTING_B[1], profile, "r", "root", "out", "teacher", episodes=[0, 2])
    assert "--dataset.episodes=[0,2]" in good
    ev = eval_command("ckpt", profile, 16, "out")
    assert f"--seed={EVAL_SEED}" in ev and not any("use_async_envs" in arg for arg in ev)
    assert "--policy.decoding.num_candidates=16" in ev and f"--eval.n_episodes={profile.eval_episodes}" in ev


def _summary(rows):
    floor = {"avg_max_reward": 0.05, "avg_max_reward_ci95": [0.04, 0.06], "pc_success": 0.0,
             "pc_success_ci95": [0.0, 3.7]}  # fmt: skip
    return {"profile": "cpu", "profile_settings": results.profile_dict(PROFILES["cpu"]), "train_seed": 1000,
            "eval_seeds": [EVAL_SEED, EVAL_SEED + 99], "eval_episodes": 100, "random_floor": floor, "rows": rows}  # fmt: skip


def _row(setting, mode, n, reward):
    name = f"{setting}_{'vanilla' if mode == 'off' else mode}"
    rewards = np.clip(reward + np.linspace(-0.2, 0.2, 10), 0, 1).tolist()
    return {"setting": setting, "variant": name, "label": mode, "mode": mode, "decoding_n": n,
            "max_rewards": rewards, "avg_max_reward": reward, "avg_max_reward_ci95": [reward - 0.05, reward + 0.05], "pc_success": 10.0,
            "pc_success_ci95": [5.0, 17.0], "final_losses": {"teacher": {"loss": 1.0, "dsm_loss": 1.0}},
            "train_wall_s": 600.0, "latency_ms_per_chunk": 3.0, "episodes_trained": 275}  # fmt: skip


def test_best_mode_and_report(tmp_path):
    rows = [_row("b", "off", 1, 0.5), _row("b", "binary", 1, 0.6), _row("b", "binary", 16, 0.65),
            _row("b", "continuous", 16, 0.7), _row("a", "off", 1, 0.6)]  # fmt: skip
    assert results.best_contrastive_mode(rows) == "continuous"
    results.write_report(_summary(rows), tmp_path)
    md = (tmp_path / "comparison.md").read_text()
    assert "Setting (b)" in md and "Setting (a)" in md and "0.700 [0.650, 0.750]" in md
    assert "| (b) contrastive beats vanilla | b_continuous N=16 | b_vanilla N=1 | 0.200 [0.200, 0.200] | yes |" in md
    assert "| (b) decoding adds over no decoding | b_binary N=16 | b_binary N=1 | 0.050" in md
    assert (tmp_path / "comparison.png").stat().st_size > 1000
    assert json.loads((tmp_path / "comparison.json").read_text())["rows"][3]["mode"] == "continuous"


@pytest.mark.slow
def test_micro_grid_end_to_end_and_resume(tmp_path):
    """b_binary through every console script on 6 scripted episodes; a rerun trains and evaluates nothing."""
    cmd = [sys.executable, str(REPO_ROOT / "examples" / "run_pusht_comparison.py"), "--profile=micro",
           f"--output_dir={tmp_path}", "--simulate", "6", "40", "--only", "b_binary"]  # fmt: skip
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=1200)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    summary = json.loads((tmp_path / "results.json").read_text())
    assert [(r["variant"], r["decoding_n"]) for r in summary["rows"]] == [("b_binary", 1), ("b_binary", 16)]
    assert summary["data"]["mixed_annotated"]["episodes"] == 6 + 2  # 6 demos + corrupted copies of a third
    for row in summary["rows"]:
        assert row["n_episodes"] == 2 and np.isfinite(row["avg_max_reward"])
        assert (
            set(row["final_losses"]) == {"teacher", "distill"}
            and "generator_contrast_loss" in row["final_losses"]["distill"]
        )
        assert f"lerobot-eval --policy.path={row['checkpoint']}" in first.stdout
    assert (tmp_path / "comparison.png").exists() and (tmp_path / "comparison.md").exists()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "lerobot-train --policy" not in again.stdout and "$ " not in again.stdout

    # The decoding-curve benchmark on this grid: distils its b_binary teacher and evaluates N = 1 and N = 4.
    res = tmp_path / "curve_results"
    curve = [sys.executable, str(REPO_ROOT / "benchmarks" / "decoding_curve.py"), f"--grid_dir={tmp_path}",
             f"--output_dir={tmp_path / 'decoding'}", "--profile=micro", "--distill_steps=2", "--candidates", "1", "4",
             f"--results_dir={res}"]  # fmt: skip
    done = subprocess.run(curve, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    payload = json.loads((res / "decoding_curve.json").read_text())
    assert [r["N"] for r in payload["rows"]] == [1, 4]
    assert payload["rows"][0]["difference_vs_plain"] == 0 and payload["rows"][0]["latency_ratio"] == 1
    assert all(r["n_episodes"] == 2 and r["chunk_ms"] > 0 for r in payload["rows"])
    assert "--policy.decoding.num_candidates=4" in payload["rows"][1]["eval_command"]
    assert "--policy.stage=distill" in payload["student"]["command"]
    assert (res / "decoding_curve.png").read_bytes().startswith(b"\x89PNG")
