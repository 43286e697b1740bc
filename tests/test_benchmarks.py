"""Smoke runs of the benchmarks (`--quick`): they finish and write the expected rows. The benchmarks and the console
scripts they start run as forks of the script server (tests/script_server.py)."""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_contrastive.policy.configuration_contrastive_consistency import DecodingConfig
from tests.processes import check_run
from lerobot_contrastive_harness.benchmarking import render

REPO = Path(__file__).resolve().parents[1]
_DEV_SPEC = importlib.util.spec_from_file_location("main_job_dev", REPO / "benchmarks" / "main_job_dev.py")
main_job_dev = importlib.util.module_from_spec(_DEV_SPEC)
_DEV_SPEC.loader.exec_module(main_job_dev)
LATENCY_ROWS = {
    "cc 1 step", "cc 3 steps", "cc teacher Heun 10", "cc 1 step N=2 generator", "cc 1 step N=4 generator",
    "cc 1 step N=8 generator", "cc 1 step N=16 generator", "cc 1 step N=4 critic", "cc 1 step N=16 critic",
    "diffusion DDPM 100", "diffusion DDIM 10",
}  # fmt: skip
THROUGHPUT_ROWS = {"cc teacher, k=4", "cc teacher, k=1", "cc distill, k=4", "cc distill, k=1",
                   "cc teacher, k=4, binary critic", "cc teacher, k=4, binary generator contrast",
                   "cc distill, k=1, binary", "cc teacher, k=4, binary, bf16 autocast",
                   "cc distill, k=1, binary, bf16 autocast", "diffusion (DDPM)",
                   "cc distill, k=1, binary, DSM and CTM jump as two passes (before)"}  # fmt: skip


def _run(script_server, script: str, out: Path) -> dict:
    """`benchmarks/<script> --quick` run as a fork of the script server, which imported torch and LeRobot
    (tests/script_server.py); its JSON result."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    # One thread: a smoke run on a busy CI box, not a measurement.
    cmd = [str(script_server.python_script), str(REPO / "benchmarks" / script), "--quick", "--threads", "1", "--out",
           str(out)]  # fmt: skip
    check_run(cmd, 120, cwd=REPO, env=env)
    return json.loads((out / script.replace(".py", ".json")).read_text())


def eval_info(folder: Path, rewards: list[float]) -> None:
    """A lerobot-eval `eval_info.json` in `folder` with these per-episode max rewards (success: reward > 0.95)."""
    folder.mkdir(parents=True)
    metrics = {"max_rewards": rewards, "successes": [r > 0.95 for r in rewards], "video_paths": []}
    (folder / "eval_info.json").write_text(json.dumps({"per_task": [{"metrics": metrics}]}))


def _check(out: Path, result: dict, rows: set[str], markdown: str) -> None:
    assert set(result["results"]["cpu"]["rows"]) == rows
    assert result["torch_threads"] == 1 and result["command"].endswith(f"--out {out}")
    assert result["commit"] and result["date"] and result["machine"]
    text = (out / markdown).read_text()
    assert text.startswith("# ") and "Command: `" in text
    assert all(f"| {row} |" in text for row in rows)


def test_latency_quick(tmp_path, script_server):
    result = _run(script_server, "latency.py", tmp_path)
    _check(tmp_path, result, LATENCY_ROWS, "latency.md")
    assert (tmp_path / "latency.png").read_bytes().startswith(b"\x89PNG")
    assert set(result["results"]["cpu"]["targets"]) == {
        "one step >= 50x faster than DDPM 100", "one step >= 5x faster than DDIM 10",
        "N=16 (default score) <= 2x N=1",
    }  # fmt: skip
    # The N = 1 row is one U-Net [64,128,256] pass at batch 1 (~38 MFLOP), not a contrastive mode's default N = 4;
    # N = 16 with the default score adds the teacher's f, expert + amateur over the 16 candidates per noise draw.
    bound, draws = result["results"]["cpu"]["roofline"], result["score_draws"]
    assert draws == DecodingConfig().score_draws
    assert 20 < bound["mflop_n1"] < 60
    assert bound["mflop_n16"] == pytest.approx((16 + 2 * 16 * draws) * bound["mflop_n1"], rel=0.1)
    assert bound["gemm_gflops"] > 0 and bound["least_ratio_n16"] > 1
    assert "Roofline of decoding" in (tmp_path / "latency.md").read_text()


def test_train_throughput_quick(tmp_path, script_server):
    result = _run(script_server, "train_throughput.py", tmp_path)
    _check(tmp_path, result, THROUGHPUT_ROWS, "train_throughput.md")
    assert all(row["samples_per_s"] > 0 for row in result["results"]["cpu"]["rows"].values())


def test_distillation_micro(tmp_path, pusht_zarr, script_server):
    """The CTM-target benchmark end to end on the real demos at the micro budget: flags reach lerobot-train/eval."""
    results = tmp_path / "results"
    python = str(script_server.python_script)  # the benchmark and its scripts as forks of one process (conftest.py)
    cmd = [python, str(REPO / "benchmarks" / "distillation.py"), "--profile=micro", "--distill_steps=2",
           f"--zarr_path={pusht_zarr}", f"--output_dir={tmp_path / 'out'}", f"--results_dir={results}",
           "--targets", "neighbour:1", "uniform:3"]  # fmt: skip
    check_run(cmd, 600, cwd=REPO, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    payload = json.loads((results / "distillation.json").read_text())
    rows = {row["name"]: row for row in payload["rows"]}
    assert set(rows) == {"teacher, 1 Heun steps", "teacher, 4 Heun steps", "student_neighbour_1", "student_uniform_3"}
    assert "--policy.ctm_jump=uniform --policy.ctm_teacher_steps=3" in rows["student_uniform_3"]["train_command"]
    assert "--policy.teacher_inference_steps=4" in rows["teacher, 4 Heun steps"]["eval_command"]
    assert rows["student_neighbour_1"]["difference_vs_baseline"] == 0
    assert all(row["n_episodes"] == 2 for row in rows.values())
    saved = json.loads((tmp_path / "out" / "runs" / "student_uniform_3" / "checkpoints" / "last" / "pretrained_model"
                        / "config.json").read_text())  # fmt: skip
    assert (saved["ctm_jump"], saved["ctm_teacher_steps"]) == ("uniform", 3)
    assert (results / "distillation.png").read_bytes().startswith(b"\x89PNG")
    assert "| student_uniform_3 | 1 |" in (results / "distillation.md").read_text()


def test_main_job_steps_quick(tmp_path, script_server):
    result = _run(script_server, "main_job_steps.py", tmp_path)
    rows = result["rows"]
    assert list(rows) == ["teacher, noise_samples_per_item=4", "teacher, noise_samples_per_item=2",
                          "teacher, noise_samples_per_item=1", "distill, ctm_teacher_steps=2",
                          "distill, ctm_teacher_steps=1"]  # fmt: skip
    reference = {"teacher": rows["teacher, noise_samples_per_item=4"], "distill": rows["distill, ctm_teacher_steps=2"]}
    for row in rows.values():  # steps in the wall time of 1000 steps of the stage's reference, loading included
        expected = 1000 * (reference[row["stage"]]["step_s"]["median"] + result["data_s"]) / (
            row["step_s"]["median"] + result["data_s"])  # fmt: skip
        assert row["steps_at_equal_wall_time"] == round(expected)
    assert "| distill, ctm_teacher_steps=2 |" in (tmp_path / "main_job_steps.md").read_text()


@pytest.mark.slow
def test_image_policy_quick(tmp_path, script_server):
    result = _run(script_server, "image_policy.py", tmp_path)
    assert {"cc teacher, k=1", "cc distill, k=1", "diffusion (DDPM)"} <= set(result["train"])
    assert {"cc 1 step, N=1", "cc 1 step, N=4", "diffusion DDIM 10"} <= set(result["latency"])
    assert 1e9 < result["flops"]["vision_fwd_bwd_per_sample"] < 1e10  # ResNet18 on 2 frames of 84x84
    assert result["loader"]["samples_per_s"] > 0 and result["torch_threads"] == 1
    text = (tmp_path / "image_policy.md").read_text()
    assert "| cc 1 step, N=4 |" in text and "Inputs of the GPU estimate" in text


def test_student_recipe_report_pairs_each_student_with_the_teacher(tmp_path):
    runs = tmp_path / "runs"
    eval_info(runs / "teacher" / "eval_N1", [0.5, 0.5, 0.5])
    eval_info(runs / "fast" / "eval_N1", [0.6, 0.7, 0.8])
    eval_info(runs / "fast" / "eval_N4", [0.5, 0.5, 0.5])
    (runs / "fast" / "flags.txt").write_text("--policy.ema_decay=0.9")
    cmd = [sys.executable, str(REPO / "benchmarks" / "student_recipe_report.py"), f"--runs={runs}", f"--out={tmp_path}"]
    check_run(cmd, 120, cwd=REPO)
    rows = json.loads((tmp_path / "student_recipe.json").read_text())["rows"]
    assert [(r["name"], r["N"]) for r in rows] == [("fast", 1), ("fast", 4)]
    assert rows[0]["vs_teacher"] == pytest.approx(0.2) and rows[1]["vs_teacher"] == pytest.approx(0.0)
    assert rows[0]["ratio_to_teacher"] == pytest.approx(1.4)
    assert "| fast | `--policy.ema_decay=0.9` | 1 | 0.700" in (tmp_path / "student_recipe.md").read_text()


def test_the_bf16_training_step_runs_the_network_in_bfloat16_as_use_amp_does():
    import torch
    from accelerate import Accelerator

    from lerobot_contrastive_harness.benchmarking.policies import contrastive_policy, dummy_batch, training_step

    batch, dtypes = dummy_batch(4, with_action=True), {}
    for bf16 in (False, True):
        torch.manual_seed(0)
        policy = contrastive_policy("cpu", stage="teacher", noise_samples_per_item=1)

        def record(module, inputs, out, bf16=bf16):
            dtypes.setdefault(bf16, out.dtype)

        hook = policy.model.generator.unet.register_forward_hook(record)
        training_step(policy, batch, Accelerator(cpu=True), bf16=bf16)()
        hook.remove()
        assert all(p.dtype == torch.float32 for p in policy.parameters())  # autocast, not a cast of the weights
    assert dtypes == {False: torch.float32, True: torch.bfloat16}


def test_main_job_dev_pairs_each_config_with_the_reference_and_chooses_among_complete_ones(tmp_path):
    runs = tmp_path / "runs"
    for seed, shift in ((1000, 0.0), (1001, 0.1)):
        eval_info(runs / "10x10" / f"s{seed}" / "eval_N4_na8", [0.4 + shift, 0.5 + shift])
        eval_info(runs / "10x10" / f"s{seed}" / "eval_N1_na4", [0.6 + shift, 0.6 + shift])
    eval_info(runs / "15x5" / "s1000" / "eval_N1_na4", [1.0, 1.0])  # the best mean, but one seed of two
    recipe = "10x10,distill:--policy.ema_decay=0.5,teacher:--policy.kernel_size=3"  # a split with extra flags
    eval_info(runs / recipe / "s1000" / "eval_N1_na4", [0.2, 0.2])

    def command(splits: list[str], decodings: list[str]) -> list[str]:
        return [sys.executable, str(REPO / "benchmarks" / "main_job_dev.py"), f"--output_dir={runs}",
                f"--results_dir={tmp_path}", "--seeds", "1000", "1001", "--name", "dev", "--report_only",
                "--splits", *splits, "--decodings", *decodings]  # fmt: skip

    splits, decodings = ["10x10", "15x5", recipe], ["4:8", "1:4"]
    for bad, message in (
        (command(splits, [*decodings, "4-8"]), "'4-8': a decoding is N:n_action_steps"),
        (command([*splits, "10x1,student:--x"], decodings), "'10x1,student:--x': a split is"),
    ):
        refused = subprocess.run(bad, capture_output=True, text=True, cwd=REPO)
        assert refused.returncode == 2 and message in refused.stderr, refused.stderr
    cmd = command(splits, decodings)
    check_run(cmd, 120, cwd=REPO)
    payload = json.loads((tmp_path / "dev.json").read_text())
    assert payload["partial"] and payload["dev_env_seeds"] == [200_000, 200_001]
    configs = {(c["split"], c["decoding"]): c for c in payload["configs"]}
    assert set(configs) == {("10x10", "4:8"), ("10x10", "1:4"), ("15x5", "1:4"), (recipe, "1:4")}
    assert configs[(recipe, "1:4")]["vs_reference"] == pytest.approx(-0.25)
    assert "vs_reference" not in configs[("10x10", "4:8")]  # the reference: the first split and decoding
    assert configs[("10x10", "1:4")]["vs_reference"] == pytest.approx(0.15)  # pooled over both seeds' episodes
    assert configs[("15x5", "1:4")]["vs_reference"] == pytest.approx(0.55) and configs[("15x5", "1:4")][
        "paired_seeds"] == [1000]  # fmt: skip
    assert payload["chosen"] == {"split": "10x10", "decoding": "1:4"}
    text = (tmp_path / "dev.md").read_text()
    assert "(PARTIAL)" in text and "| 10 + 10 (chosen) | 1 | 4 | 0.600, 0.700 | 0.650 |" in text
    assert "| 10 + 10, teacher `--policy.kernel_size=3`, distill `--policy.ema_decay=0.5` | 1 | 4 | 0.200 |" in text
    check_run([*cmd, "--check", "--name", "check"], 120, cwd=REPO)  # a check on other data chooses nothing
    assert json.loads((tmp_path / "check.json").read_text())["chosen"] is None
    assert "(chosen)" not in (tmp_path / "check.md").read_text()
    # pc_success, pooled over each config's seeds and paired with the chosen config's episodes (success: > 0.95)
    successes = render.main_job_dev_pc_success(payload)
    assert "| 15 + 5 | 1 | 4 | 2 / 2 | 100.0 [34.2, 100.0] | +100.0 [+100.0, +100.0] | +0.400 [+0.400, +0.400] |" in (
        successes)  # fmt: skip
    assert "| 10 + 10 | 1 | 4 | 0 / 4 | 0.0 [0.0, 49.0] | 0 (chosen) | 0 (chosen) |" in successes
    assert successes.index("| 15 + 5 |") < successes.index("| 10 + 10 | 1 | 4 |")  # the most successes first


def test_main_job_dev_hands_each_recipe_to_the_main_job_and_shares_a_teacher_per_teacher_recipe(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(main_job_dev.subprocess, "run", lambda command, env, **kwargs: calls.append(env))
    recipes = ["1000x1000", "1000x1140,distill:--policy.ctm_teacher_steps=1,distill:--policy.ema_decay=0.95",
               "1200x1000,teacher:--policy.noise_samples_per_item=2"]  # fmt: skip
    for recipe in recipes:
        main_job_dev.evaluate(tmp_path, tmp_path / "data", recipe, [1000, 1001], 1001, "1:4", 50)
    plain, distill_flags, teacher_flags = calls
    assert plain["TEACHER"] == distill_flags["TEACHER"] != teacher_flags["TEACHER"]  # one teacher per teacher recipe
    assert len({env["OUT"] for env in calls}) == 3 and all(env["EVAL_SEED"] == "200000" for env in calls)
    assert all((env["TEACHER_SEED"], env["SEED"]) == ("1000", "1001") for env in calls)  # the teacher at seeds[0]
    assert (distill_flags["DISTILL_STEPS"], distill_flags["DISTILL_FLAGS"], distill_flags["TEACHER_FLAGS"]) == (
        "1140", "--policy.ctm_teacher_steps=1 --policy.ema_decay=0.95", "")  # fmt: skip
    assert (teacher_flags["TEACHER_STEPS"], teacher_flags["TEACHER_FLAGS"]) == (
        "1200", "--policy.noise_samples_per_item=2")  # fmt: skip


def test_segment_students_trains_the_chosen_recipe_on_both_label_copies(capsys):
    from benchmarks import segment_students

    segment_students.main(["--k", "10"])
    lines = capsys.readouterr().out.splitlines()
    assert any("--keep_intact=10" in line and "--window=30" in line for line in lines)
    trains = [line for line in lines if line.startswith("lerobot-train")]
    assert len(trains) == 4 and all("--policy.contrastive.good_batch_fraction=0.67" in line for line in trains)
    assert sum("window_bias_k10_segments" in line for line in trains) == 2
    assert sum(line.startswith("lerobot-eval") for line in lines) == 2  # no contrast: N = 1 only
    segment_students.main(["--recipe", "binary"])
    assert sum(line.startswith("lerobot-eval") for line in capsys.readouterr().out.splitlines()) == 4
    with pytest.raises(SystemExit, match="--k=206"):
        segment_students.main(["--k", "206"])


def test_segment_students_pairs_segments_against_whole_labels_by_episode_and_seed(tmp_path):
    from benchmarks import segment_students

    rewards = {("whole", 1000): [0.5, 0.6, 0.7], ("segments", 1000): [0.6, 0.6, 0.9],
               ("whole", 1001): [0.4, 0.4, 0.4], ("segments", 1001): [0.4, 0.5, 0.3]}  # fmt: skip
    for (labels, seed), values in rewards.items():
        name = segment_students.run_name(segment_students.run_base("ambient", labels, 10, seed), 1)
        (tmp_path / "evals" / name).mkdir(parents=True)
        metrics = {"max_rewards": values, "successes": [v > 0.85 for v in values], "video_paths": []}
        (tmp_path / "evals" / name / "eval_info.json").write_text(json.dumps({"per_task": [{"metrics": metrics}]}))
    segment_students.report(tmp_path, "ambient", 10, [1000, 1001], results_dir=tmp_path / "results")
    (diff,) = json.loads((tmp_path / "results" / "segment_students.json").read_text())["segments_minus_whole"]
    assert diff["N"] == 1 and diff["train_seeds"] == [1000, 1001]
    assert diff["diff"] == pytest.approx(0.1 / 2) and diff["per_seed_diff"] == pytest.approx({"1000": 0.1, "1001": 0.0})
    assert diff["success_diff"] == pytest.approx(100 / 6)
    assert "| 1 | +0.050 [" in (tmp_path / "results" / "segment_students.md").read_text()
