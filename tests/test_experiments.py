"""The Push-T comparison runner: statistics, parsing, commands, the pair scheduler, the report, and the micro
profile end to end.

The scheduler / runner tests replace the console scripts by fakes that write what they would write; the
end-to-end test uses scripted gym-pusht episodes (never skips) and runs the real console scripts: dataset
tools, lerobot-train (teacher + distill, and LeRobot's diffusion peer), lerobot-eval with N = 1 and N = 4,
then a resumed rerun; the runner and its scripts run as forks of the script server (tests/script_server.py).
"""

import dataclasses
import json
import subprocess
import threading
import time
import zlib
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from lerobot_contrastive_harness.experiments import results
from lerobot_contrastive_harness.experiments.datasets import OLD_LABEL_FLAGS, RECIPES, Datasets, corrupted_subset
from lerobot_contrastive_harness.experiments.runner import GridRunner, steps_per_second
from lerobot_contrastive_harness.experiments.scheduler import Job, JobsFailed, run_jobs
from lerobot_contrastive_harness.experiments.variants import (
    ABLATIONS,
    DECODING_N,
    EVAL_SEED,
    PEER,
    PROFILES,
    SETTING_B,
    all_variants,
    eval_command,
    peer_command,
    peer_steps,
    setting_a,
    train_command,
)
from lerobot_contrastive_harness.run_info import machine_info

from .conftest import REPO_ROOT
from tests.processes import finish, run_command, start


def _wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson's score interval written out (not scipy's binomtest)."""
    p = successes / n
    centre, half = p + z * z / (2 * n), z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


# Max rewards of two policies on the same 12 episodes: correlated (a hard seed is hard for both), differences vary.
_A = [0.91, 0.35, 0.62, 0.78, 0.12, 0.55, 0.99, 0.41, 0.70, 0.26, 0.83, 0.48]
_B = [0.80, 0.30, 0.66, 0.60, 0.05, 0.51, 0.90, 0.22, 0.69, 0.20, 0.71, 0.47]


def test_mean_ci95_is_scipys_t_interval():
    x = np.array(_A)
    mean, ci = results.mean_ci95(x)
    expected = stats.ttest_1samp(x, 0.0).confidence_interval(0.95)
    assert mean == pytest.approx(x.mean()) and ci == pytest.approx([expected.low, expected.high], rel=1e-12)
    # Written out: t(0.975, 3) = 3.1824, sample std (ddof 1) = 0.40825, sem = 0.20412.
    mean, (lo, hi) = results.mean_ci95([0.0, 1.0, 0.5, 0.5])
    assert mean == 0.5 and hi - mean == pytest.approx(3.1824 * 0.20412, rel=1e-4) and lo == pytest.approx(1 - hi)
    # One episode, or all alike: no spread to estimate, a zero-width interval at the mean (scipy says nan).
    assert results.mean_ci95([0.3]) == (0.3, [0.3, 0.3]) and results.mean_ci95([0.2] * 5)[1] == pytest.approx([0.2] * 2)


def test_paired_difference_is_scipys_paired_t():
    diff, ci = results.paired_difference(_A, _B)
    paired = stats.ttest_rel(_A, _B).confidence_interval(0.95)
    assert diff == pytest.approx(np.mean(_A) - np.mean(_B)) and ci == pytest.approx([paired.low, paired.high])
    assert ci[0] > 0  # a beats b on these episodes: the pairing removes the episodes' shared difficulty ...
    unpaired = stats.ttest_ind(_A, _B).confidence_interval(0.95)
    assert unpaired.low < 0 < unpaired.high  # ... which an unpaired interval does not
    assert ci[1] - ci[0] < (unpaired.high - unpaired.low) / 3
    swapped, (lo, hi) = results.paired_difference(_B, _A)
    assert swapped == pytest.approx(-diff) and [lo, hi] == pytest.approx([-ci[1], -ci[0]])


def test_success_ci95_is_wilsons_interval():
    for successes, n in ((5, 10), (3, 10), (0, 8), (12, 12), (1, 50)):
        pct, ci = results.success_ci95([True] * successes + [False] * (n - successes))
        assert pct == pytest.approx(100 * successes / n)
        assert ci == pytest.approx([100 * v for v in _wilson(successes, n)], abs=1e-9)
    assert results.success_ci95([True] * 3 + [False] * 7)[1] == pytest.approx([10.78, 60.32], abs=0.01)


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


def _variant(name):
    return next(v for v in all_variants("binary") if v.name == name)


def test_teacher_then_distill_commands():
    profile = PROFILES["cpu"]
    binary = _variant("b_binary")
    teacher = train_command(binary, profile, "r", "root", "out/teacher", "teacher")
    distill = train_command(binary, profile, "r", "root", "out/distill", "distill", teacher_path="out/t/ckpt")
    assert "--policy.stage=teacher" in teacher and "--policy.stage=distill" in distill
    assert "--policy.teacher_path=out/t/ckpt" in distill and not any("teacher_path" in a for a in teacher)
    assert "--steps=1000" in teacher and "--steps=1000" in distill and "--seed=1000" in teacher
    # The teacher learns from 4 noise levels per sample after a 100-step warm-up; the distillation from 1, 20.
    assert "--policy.noise_samples_per_item=4" in teacher and "--policy.scheduler_warmup_steps=100" in teacher
    assert "--policy.noise_samples_per_item=1" in distill and "--policy.scheduler_warmup_steps=20" in distill
    assert "--policy.noise_samples_per_item=4" not in distill
    assert "--policy.contrastive.mode=binary" in distill
    with pytest.raises(ValueError, match="teacher_path"):
        train_command(binary, profile, "r", "root", "out", "distill")
    # `off`, the default, is not passed.
    assert not any(
        "contrastive.mode" in arg for arg in train_command(SETTING_B[0], profile, "r", "root", "o", "teacher")
    )
    good = train_command(SETTING_B[1], profile, "r", "root", "out", "teacher", episodes=[0, 2])
    assert good[-1] == "--dataset.episodes=[0,2]"


def test_decodings_and_eval_commands():
    assert {v.name: v.decodings for v in (*SETTING_B, *setting_a("continuous"))} == {
        "b_vanilla": (1,), "b_good_only": (1,), "b_binary": (1, 4), "b_continuous": (1, 4), "a_vanilla": (1,),
        "a_continuous": (1, 4)}  # fmt: skip
    assert DECODING_N == 4 and PEER.decodings == (None,)
    profile = PROFILES["cpu"]
    ev = eval_command("ckpt", profile, 4, "out")
    assert f"--seed={EVAL_SEED}" in ev and "--eval.use_async_envs=false" not in ev and "--eval.n_episodes=100" in ev
    assert ev[-1] == "--policy.decoding.num_candidates=4"
    assert "--env.visualization_width=96" in ev and "--env.visualization_height=96" in ev  # small videos
    assert "--seed=200000" in eval_command("ckpt", profile, 1, "out", seed=200_000)
    micro = eval_command("ckpt", PROFILES["micro"], 1, "out")
    assert "--eval.use_async_envs=false" in micro and "--env.episode_length=50" in micro
    assert not any(arg.startswith("--env.episode_length") for arg in ev)  # LeRobot's 300 steps
    assert not any("decoding" in arg for arg in eval_command("ckpt", profile, None, "out"))


def test_ablations_change_one_thing():
    profile = PROFILES["cpu"]
    names = {v.name: v for v in ABLATIONS}
    assert set(names) == {"b_binary_critic", "b_binary_old_labels", "b_bias_vanilla", "b_bias_binary"}
    base = train_command(_variant("b_binary"), profile, "r", "root", "o", "teacher")
    critic = train_command(names["b_binary_critic"], profile, "r", "root", "o", "teacher")
    assert set(critic) - set(base) == {"--policy.contrastive.contrast=critic"}
    assert names["b_binary_old_labels"].dataset == "mixed_annotated_old"
    assert RECIPES["mixed_annotated_old"].flags == OLD_LABEL_FLAGS and RECIPES["mixed_annotated"].flags == ()
    assert RECIPES["bias_copies"].kind == "bias" and RECIPES["copies"].kind == "ou"
    assert names["b_bias_binary"].dataset == names["b_bias_vanilla"].dataset == "bias_annotated"
    assert RECIPES["bias_annotated"].source == "bias_mixed"
    assert RECIPES["bias_mixed"].sources == ("clean_flagged", "bias_copies")


def test_peer_command_is_lerobot_diffusion():
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    cmd = peer_command(PROFILES["cpu"], "r", "root", "out", 1234)
    assert cmd[:2] == ["lerobot-train", "--policy.type=diffusion"] and "--steps=1234" in cmd
    for flag in ("--policy.down_dims=[32,64,128]", "--policy.horizon=16", "--policy.n_obs_steps=2",
                 "--policy.n_action_steps=8", "--policy.noise_scheduler_type=DDIM", "--dataset.root=root"):  # fmt: skip
        assert flag in cmd
    assert not any("contrastive" in arg or "stage" in arg for arg in cmd)
    fields = {f.name for f in dataclasses.fields(DiffusionConfig)}
    for profile in PROFILES.values():  # every peer flag is a field of LeRobot's DiffusionConfig
        assert set(profile.peer_policy) <= fields


def test_peer_budget_in_steps():
    # 100 calibration steps took 60 s at 2 steps/s: 10 s of start-up, paid once by the real run as well.
    assert peer_steps(1000.0, 60.0, 100, 2.0) == 1980
    assert peer_steps(5.0, 60.0, 100, 2.0) == 1  # a budget below the start-up still trains one step
    with pytest.raises(ValueError):
        peer_steps(100.0, 60.0, 100, 0.0)
    # The rate is measured between progress updates: the start-up before the first one does not count.
    assert steps_per_second([(30.0, 0), (31.0, 1), (35.0, 9)], 9, 36.0) == pytest.approx(2.0)
    assert steps_per_second([(30.0, 9)], 9, 36.0) == pytest.approx(0.25)


def test_scheduler_runs_two_at_once_in_priority_order_and_skips_dependents_of_failures():
    lock, active, peak, order = threading.Lock(), [0], [0], []

    def job(name, fail=False):
        def fn():
            with lock:
                active[0] += 1
                peak[0] = max(peak[0], active[0])
                order.append(name)
            time.sleep(0.05)
            with lock:
                active[0] -= 1
            if fail:
                raise RuntimeError(f"{name} broke")

        return fn

    jobs = [Job("a", job("a")), Job("b", job("b")), Job("c", job("c"), ("a",)), Job("d", job("d", fail=True)),
            Job("e", job("e"), ("d",)), Job("f", job("f"), ("e",)), Job("g", job("g"))]  # fmt: skip
    with pytest.raises(JobsFailed) as info:
        run_jobs(jobs, workers=2)
    assert peak[0] == 2 and order[:2] == ["a", "b"] and order.index("c") > order.index("a")
    assert set(order) == {"a", "b", "c", "d", "g"}
    assert set(info.value.errors) == {"d"} and info.value.skipped == ["e", "f"]
    with pytest.raises(ValueError, match="unknown"):
        run_jobs([Job("x", lambda: None, ("y",))])


def noisy_rewards(mean: float, key: str, spread: float, n: int = 10) -> list[float]:
    """`n` per-episode max rewards with exactly this `mean`, spread differently for each `key` (a run's name), so
    the differences between two runs vary from episode to episode (mean +- spread stays inside [0, 1])."""
    noise = np.random.default_rng(zlib.crc32(key.encode())).uniform(-spread, spread, n)
    return (mean + noise - noise.mean()).tolist()


def assert_paired_t(claim: dict, a: dict, b: dict) -> None:
    """A claim's differences and their intervals are scipy's paired t over the two rows' episodes."""
    for diff, ci, key, scale in (
        ("diff", "ci95", "max_rewards", 1),
        ("success_diff", "success_ci95", "successes", 100),
    ):
        x, y = scale * np.asarray(a[key], float), scale * np.asarray(b[key], float)  # success: percentage points
        assert claim[diff] == pytest.approx(np.mean(x - y))
        if np.std(x - y) > 0:
            expected = stats.ttest_rel(x, y).confidence_interval(0.95)
            assert claim[ci] == pytest.approx([expected.low, expected.high]) and claim[ci][0] < claim[ci][1]
        else:
            assert claim[ci] == pytest.approx([np.mean(x - y)] * 2)


class FakeScripts:
    """Stands in for GridRunner.run: writes what each console script would write; records the calls."""

    REWARDS = {"b_vanilla": 0.5, "b_binary": 0.6, "b_continuous": 0.7, "b_diffusion": 0.3}

    def __init__(self, out: Path, wall_s: float = 50.0):
        self.out, self.wall_s, self.calls, self.lock = out, wall_s, [], threading.Lock()
        self.active = self.peak = 0

    def __call__(self, cmd, log_name=None, label="", trace=None):
        args = dict(a[2:].split("=", 1) for a in cmd[1:] if a.startswith("--") and "=" in a)
        with self.lock:
            self.calls.append(cmd)
            self.active += 1
            self.peak = max(self.peak, self.active)
        time.sleep(0.02)
        if cmd[0] == "lerobot-train":
            (Path(args["output_dir"]) / "checkpoints/last/pretrained_model").mkdir(parents=True)
            (self.out / "logs").mkdir(exist_ok=True)
            (self.out / "logs" / f"{log_name}.log").write_text("INFO step:2 smpl:16 loss:1.000 dsm_loss:0.500\n")
            if trace is not None:
                trace += [(10.0, 1), (11.0, 3)]  # 2 steps/s
        elif cmd[0] == "lerobot-eval":
            variant = args["policy.path"].split("/runs/")[1].split("/")[0]
            n = args.get("policy.decoding.num_candidates")
            reward = self.REWARDS.get(variant, 0.4) + (0.05 if n == "4" else 0)
            rewards = noisy_rewards(reward, f"{variant}_N{n}", 0.1)
            Path(args["output_dir"]).mkdir(parents=True)
            (Path(args["output_dir"]) / "eval_info.json").write_text(json.dumps({"per_task": [{"metrics": {
                "max_rewards": rewards, "successes": [r > 0.95 for r in rewards], "video_paths": []}}]}))  # fmt: skip
        else:  # dataset tools: a dataset of 9 episodes (3 appended copies in the mixed ones), 2 labelled bad
            root = Path(args.get("new_root") or args["root"])
            (root / "meta" / "quality").mkdir(parents=True)
            n = 12 if "merge" in args.get("operation.type", "") or "mixed" in str(root) else 9
            (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": n}))
            (root / "meta" / "quality" / "good_episodes.json").write_text(json.dumps(list(range(n - 2))))
            (root / "meta" / "corruption.json").write_text(json.dumps({"config": {"kind": args.get("kind")}}))
        with self.lock:
            self.active -= 1
        return self.wall_s


def _fake_grid(tmp_path, monkeypatch, fake=None, profile=None):
    floor = {"avg_max_reward": 0.05, "avg_max_reward_ci95": [0.04, 0.06], "pc_success": 0.0,
             "pc_success_ci95": [0.0, 3.7]}  # fmt: skip

    def fake_floor(n, seed, cache):
        cache.parent.mkdir(parents=True, exist_ok=True)
        cache.write_text(json.dumps(floor))
        return floor

    monkeypatch.setattr(results, "random_floor", fake_floor)
    monkeypatch.setattr(results, "chunk_latency_ms", lambda checkpoint, n: 1.0)
    monkeypatch.setattr(results, "bar_chart", lambda summary, path: path.write_bytes(b"png"))
    profile = profile or dataclasses.replace(PROFILES["micro"], eval_episodes=10, peer_max_steps=None)
    runner = GridRunner(profile, tmp_path, zarr_path=Path("fake.zarr"))
    fake = fake or FakeScripts(runner.out)
    runner.run = fake
    runner.data = Datasets(runner.out / "data", fake, Path("fake.zarr"))
    return runner, fake


def test_grid_runs_pairs_writes_partial_reports_and_resumes(tmp_path, monkeypatch):
    runner, fake = _fake_grid(tmp_path, monkeypatch)
    titles = []
    report = runner.report

    def spy():
        summary = report()
        titles.append((summary["partial"], (tmp_path / "comparison.md").read_text().splitlines()[0]))
        return summary

    runner.report = spy
    summary = runner.run_grid()
    assert fake.peak == 2  # two chains at a time
    assert not summary["partial"] and summary["progress"] == {"done": 17, "total": 17}
    on_disk = json.loads((tmp_path / "comparison.json").read_text())
    assert on_disk["commit"] and on_disk["machine"] and on_disk["date"]
    assert on_disk["command"] == machine_info()["command"]  # this process's own command line (pytest or a worker)
    # Rewritten after every evaluation, partial (and PARTIAL in the title) until the last one.
    assert all(p and "PARTIAL" in t for p, t in titles[:-2]) and titles[-1] == (False, titles[-1][1])
    assert "PARTIAL" not in titles[-1][1] and len(titles) >= 17
    runs = [r["run"] for r in summary["rows"]]
    assert (
        runs[:6]
        == ["b_vanilla_N1", "b_good_only_N1", "b_binary_N1", "b_binary_N4", "b_continuous_N1", "b_continuous_N4"]
        and runs[6] == "b_diffusion"
    )
    assert "a_continuous_N4" in runs and "b_bias_binary_N4" in runs  # setting (a) got the best mode of (b)
    # Every contrastive_consistency variant trained teacher -> distill, the distill from its own teacher.
    trains = [c for c in fake.calls if c[0] == "lerobot-train"]
    for name in ("b_vanilla", "b_binary_critic", "a_continuous"):
        teacher, distill = [c for c in trains if f"--output_dir={tmp_path}/runs/{name}/teacher" in c or
                            f"--output_dir={tmp_path}/runs/{name}/distill" in c]  # fmt: skip
        assert f"--policy.teacher_path={tmp_path}/runs/{name}/teacher/checkpoints/last/pretrained_model" in distill
    # The peer: b_vanilla took 2 x 50 s; calibration 3 steps in 50 s at 2 steps/s -> (100 - 48.5) x 2 = 103 steps.
    peer = [c for c in trains if "--policy.type=diffusion" in c]
    assert ["--steps=3" in peer[0], "--steps=103" in peer[1]] == [True, True]
    assert summary["peer"]["steps"] == 103 and summary["peer"]["budget_s"] == 100.0 and not summary["peer"]["capped"]
    annotate = [c for c in fake.calls if c[0] == "lerobot-contrastive-annotate"]
    old = next(c for c in annotate if "mixed_annotated_old.partial" in c[4])
    assert old[5:] == list(OLD_LABEL_FLAGS)
    assert set(summary["labels_vs_ground_truth"]) == {"mixed_annotated", "mixed_annotated_old", "bias_annotated"}
    md = (tmp_path / "comparison.md").read_text()
    by = {r["run"]: r for r in summary["rows"]}
    ci = stats.ttest_rel(by["b_binary_N4"]["max_rewards"], by["b_vanilla_N1"]["max_rewards"]).confidence_interval()
    assert (
        f"| (b) binary, default decoding vs vanilla | b_binary_N4 | b_vanilla_N1 | +0.150 [{ci.low:+.3f}, {ci.high:+.3f}]"
        in md
    )
    assert ci.high - ci.low > 0.02
    for claim in results.claims(summary["rows"]):
        assert_paired_t(claim, by[claim["a"]], by[claim["b"]])
    assert "| vanilla | 88.32 | 50.00 (b_vanilla_N1) |" in md

    # Resume: nothing is run again, the report is the same.
    again, idle = _fake_grid(tmp_path, monkeypatch)
    assert again.run_grid()["rows"] == summary["rows"] and idle.calls == []
    # Other seeds: evaluations only, beside the main ones.
    other, fake2 = _fake_grid(tmp_path, monkeypatch)
    other.eval_seed, other.suffix = 200_000, "_seed200000"
    other.run_grid(only={"b_vanilla"})
    assert [c[0] for c in fake2.calls] == ["lerobot-eval"] and "--seed=200000" in fake2.calls[0]
    assert (tmp_path / "evals" / "b_vanilla_N1_seed200000").is_dir() and (
        tmp_path / "comparison_seed200000.md"
    ).exists()


def test_grid_refuses_a_folder_trained_with_another_recipe(tmp_path, monkeypatch):
    runner, _ = _fake_grid(tmp_path, monkeypatch)
    runner.run_grid(only={"b_vanilla"})
    changed, _ = _fake_grid(
        tmp_path, monkeypatch, profile=dataclasses.replace(PROFILES["micro"], teacher_steps=5, peer_max_steps=None)
    )
    with pytest.raises(RuntimeError, match="another recipe"):
        changed.run_grid(only={"b_vanilla"})
    # Evaluation-only fields do not make a trained folder stale, nor does a marker written before one existed.
    marker = tmp_path / "runs" / "b_vanilla" / "train.json"
    info = json.loads(marker.read_text())
    del info["recipe"]["profile"]["eval_async_envs"]
    marker.write_text(json.dumps(info))
    evals_only, fake = _fake_grid(tmp_path, monkeypatch, profile=dataclasses.replace(
        PROFILES["micro"], eval_episodes=3, eval_batch_size=3, eval_async_envs=True, eval_episode_length=None,
        peer_max_steps=None))  # fmt: skip
    assert evals_only._trained(SETTING_B[0])["variant"] == "b_vanilla" and fake.calls == []


def test_only_the_peer_brings_b_vanilla_training(tmp_path, monkeypatch):
    runner, fake = _fake_grid(tmp_path, monkeypatch)
    assert [j.name for j in runner.jobs(only={"b_diffusion"})] == [
        "random floor", "train b_vanilla", "train b_diffusion", "eval b_diffusion"]  # fmt: skip
    with pytest.raises(ValueError, match="unknown variants"):
        runner.jobs(only={"b_nonsense"})
    summary = runner.run_grid(only={"b_diffusion"})
    assert [r["run"] for r in summary["rows"]] == ["b_diffusion"] and summary["partial"]
    assert not any(c[0] == "lerobot-eval" and "b_vanilla" in " ".join(c) for c in fake.calls)

    # A stale calibration (a busier session, 10x slower) left by an interrupted peer run is not reused: the peer is
    # calibrated again right before its training, so it gets the same 103 steps as in the full grid above.
    (tmp_path / "runs" / "b_diffusion" / "train.json").unlink()
    (tmp_path / "runs" / "b_diffusion" / "calibration.json").write_text(
        json.dumps({"steps": 3, "wall_s": 500.0, "steps_per_s": 0.2, "overhead_s": 485.0, "command": ""})
    )
    again = runner.run_grid(only={"b_diffusion"})
    assert again["peer"]["steps"] == 103 and again["peer"]["steps_per_s"] == 2.0


def _summary(rows, partial=False):
    floor = {"avg_max_reward": 0.05, "avg_max_reward_ci95": [0.04, 0.06], "pc_success": 0.0,
             "pc_success_ci95": [0.0, 3.7]}  # fmt: skip
    return {"profile": "cpu", "profile_settings": results.profile_dict(PROFILES["cpu"]), "train_seed": 1000,
            "eval_seeds": [EVAL_SEED, EVAL_SEED + 9], "eval_episodes": 10, "random_floor": floor, "rows": rows,
            "partial": partial, "progress": {"done": len(rows), "total": 17}}  # fmt: skip


def _row(variant, n, reward, setting="b", mode="off", group="main", stage="student", successes=0, losses=None):
    run = variant if n is None else (f"{variant}_teacher" if stage == "teacher" else f"{variant}_N{n}")
    rewards = noisy_rewards(reward, run, 0.2)
    return {"run": run, "variant": variant, "group": group, "setting": setting, "label": variant, "mode": mode,
            "policy_stage": stage, "decoding_n": n, "max_rewards": rewards, "avg_max_reward": float(np.mean(rewards)),
            "avg_max_reward_ci95": [reward - 0.05, reward + 0.05], "successes": [i < successes for i in range(10)],
            "pc_success": 10.0 * successes, "pc_success_ci95": [max(0, 10 * successes - 9), 10 * successes + 9],
            "final_losses": {"train": losses} if losses else {"teacher": {"loss": 1.0, "dsm_loss": 1.0}},
            "train_wall_s": 600.0,
            "latency_ms_per_chunk": 3.0, "episodes_trained": 275}  # fmt: skip


def test_report_paired_differences_and_partial_title(tmp_path):
    rows = [_row("b_vanilla", 1, 0.5), _row("b_binary", 1, 0.6, mode="binary", successes=3),
            _row("b_binary", 4, 0.65, mode="binary", successes=4), _row("b_continuous", 4, 0.7, mode="continuous"),
            _row("b_good_only", 1, 0.3),
            _row("b_diffusion", None, 0.3, group="peer", stage="peer", losses={"loss": 0.07}),
            _row("b_binary_critic", 4, 0.6, mode="binary", group="ablation"),
            _row("b_binary_old_labels", 1, 0.55, mode="binary", group="ablation"),
            _row("b_binary", 1, 0.7, mode="binary", stage="teacher"), _row("a_vanilla", 1, 0.6, setting="a")]  # fmt: skip
    assert results.best_contrastive_mode(rows) == "continuous"
    found = {c["claim"]: c for c in results.claims(rows)}
    assert found["(b) binary, training alone (N=1) vs vanilla"]["diff"] == pytest.approx(0.1)
    assert found["(b) binary, training alone (N=1) vs vanilla"]["success_diff"] == pytest.approx(30.0)
    assert found["(b) binary (default N) vs good-only"]["diff"] == pytest.approx(0.35)
    assert found["(b) binary (default N) vs LeRobot diffusion, same wall clock"]["diff"] == pytest.approx(0.35)
    assert found["b_binary: one-step student (N=1) vs its teacher"]["ratio"] == pytest.approx(0.6 / 0.7)
    assert "held-bias copies: binary N=1 vs vanilla" not in found  # not run: no claim
    assert found["ablation: current labels vs old label defaults (binary, N=1)"]["diff"] == pytest.approx(0.05)
    assert "ablation: current labels vs old label defaults (binary, default N)" not in found  # its N=4 not run
    by = {r["run"]: r for r in rows}
    for claim in found.values():
        assert_paired_t(claim, by[claim["a"]], by[claim["b"]])
    results.write_report(_summary(rows, partial=True), [tmp_path, tmp_path / "published"])
    for suffix in (".json", ".md", ".png"):  # rendered once, the same bytes in every folder (--results_dir)
        name = f"comparison{suffix}"
        assert (tmp_path / "published" / name).read_bytes() == (tmp_path / name).read_bytes()
    md = (tmp_path / "comparison.md").read_text()
    assert md.startswith("# Push-T comparison, `cpu` profile (PARTIAL: 10 of 17 evaluations)")
    good = stats.ttest_rel(by["b_good_only_N1"]["max_rewards"], by["b_vanilla_N1"]["max_rewards"]).confidence_interval()
    line = f"| (b) good-only vs vanilla | b_good_only_N1 | b_vanilla_N1 | -0.200 [{good.low:+.3f}, {good.high:+.3f}] | 0.60 |"
    assert line in md and good.low < -0.2 < good.high < 0
    # The verdict column reads the interval: above 0, below 0, or across it (each occurs here).
    verdicts = []
    for claim in found.values():
        row = next(line for line in md.splitlines() if line.startswith(f"| {claim['claim']} |"))
        lo, hi = claim["ci95"]
        verdicts.append("yes" if lo > 0 else ("no: a is worse" if hi < 0 else "no: within the interval"))
        assert row.endswith(f"| {verdicts[-1]} |")
    assert set(verdicts) == {"yes", "no: a is worse", "no: within the interval"}
    assert "## Ablations" in md and "## Teachers" in md and "## Peer" in md
    assert "| contrastive | 92.46 | 70.00 (b_continuous_N4) |" in md
    assert "pc_success" in md and "| b_diffusion: b_diffusion | peer | - |" in md
    assert "| train: loss 0.07 |" in md and "| teacher: dsm_loss 1 |" in md  # the total only where it is alone
    assert (tmp_path / "comparison.png").read_bytes().startswith(b"\x89PNG")
    assert json.loads((tmp_path / "comparison.json").read_text())["partial"] is True
    complete = results.markdown(_summary(rows, partial=False))
    assert "PARTIAL" not in complete.splitlines()[0]


@pytest.mark.slow
def test_micro_grid_end_to_end_and_resume(tmp_path, script_server):
    """b_binary and the diffusion peer (with b_vanilla's training) through every console script on 6 scripted
    episodes, two at a time; a rerun trains and evaluates nothing."""
    python = str(script_server.python_script)  # the runner and its scripts as forks of one process (conftest.py)
    cmd = [python, str(REPO_ROOT / "examples" / "run_pusht_comparison.py"), "--profile=micro",
           f"--output_dir={tmp_path}", "--simulate", "6", "40", "--only", "b_binary", "b_diffusion",
           "--eval_teacher"]  # fmt: skip
    first = run_command(cmd, 2400)  # a hang, not a busy machine
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    summary = json.loads((tmp_path / "results.json").read_text())
    assert [r["run"] for r in summary["rows"]] == ["b_binary_N1", "b_binary_N4", "b_binary_teacher", "b_diffusion"]
    assert summary["partial"] and summary["data"]["mixed_annotated"]["episodes"] == 6 + 2  # + copies of a third
    binary, teacher, peer = summary["rows"][0], summary["rows"][2], summary["rows"][3]
    assert teacher["policy_stage"] == "teacher" and teacher["checkpoint"].endswith(
        "runs/b_binary/teacher/checkpoints/last/pretrained_model"
    )
    for row in summary["rows"]:
        # Each row is lerobot-eval's output on the grid's env seeds, its interval the t interval of its episodes.
        assert row["seeds"] == [EVAL_SEED, EVAL_SEED + 1] and row["latency_ms_per_chunk"] > 0
        on_disk = results.episode_metrics(tmp_path / "evals" / row["run"] / "eval_info.json", EVAL_SEED)
        assert {k: row[k] for k in on_disk} == on_disk and len(row["max_rewards"]) == row["n_episodes"] == 2
        assert row["avg_max_reward_ci95"] == pytest.approx(results.mean_ci95(row["max_rewards"])[1])
        assert f"lerobot-eval --policy.path={row['checkpoint']}" in first.stdout
        for terms in row["final_losses"].values():
            assert terms and all(np.isfinite(v) for v in terms.values())
    assert (
        set(binary["final_losses"]) == {"teacher", "distill"}
        and "generator_contrast_loss" in binary["final_losses"]["teacher"]
        and "generator_contrast_loss" not in binary["final_losses"]["distill"]  # the teacher's f scores
    )
    assert binary["checkpoint"].endswith("runs/b_binary/distill/checkpoints/last/pretrained_model")
    assert peer["train_steps"] == {"train": summary["peer"]["steps"]} and summary["peer"]["budget_s"] > 0
    assert summary["peer"]["steps"] <= 4  # the micro profile's cap
    md = (tmp_path / "comparison.md").read_text()
    assert "--policy.type=diffusion" in first.stdout and "PARTIAL" in md
    (decoding,) = [c for c in results.claims(summary["rows"]) if c["claim"] == "(b) binary: decoding, default N vs N=1"]
    assert_paired_t(decoding, summary["rows"][1], binary)
    assert (
        f"| {decoding['claim']} | b_binary_N4 | b_binary_N1 | {results.interval(decoding['diff'], decoding['ci95'], 3, True)} |"
        in md
    )
    assert (tmp_path / "comparison.png").read_bytes().startswith(b"\x89PNG")
    again = run_command(cmd, 600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "lerobot-train --policy" not in again.stdout and "$ " not in again.stdout
    assert json.loads((tmp_path / "results.json").read_text())["rows"] == summary["rows"]  # read back, not rerun

    # --report_only re-renders the tables from the finished evaluations (after a change of the report code),
    # the teachers' rows included although the flag that evaluated them is not repeated.
    (tmp_path / "comparison.md").unlink()
    without_flag = [c for c in cmd if c != "--eval_teacher"]
    report = run_command([*without_flag, "--report_only"], 300)
    assert report.returncode == 0, report.stderr[-3000:]
    md = (tmp_path / "comparison.md").read_text()
    assert "$ " not in report.stdout and "b_binary_N4" in md and "## Teachers" in md
    assert json.loads((tmp_path / "results.json").read_text())["progress"] == summary["progress"]
    empty = run_command([*cmd[:3], f"--output_dir={tmp_path / 'none'}", "--report_only"], 300)
    assert empty.returncode == 2 and "nothing to report" in empty.stderr

    # The decoding-curve benchmark on this grid (distils its b_binary teacher, evaluates N = 1 and N = 4) and the
    # student-gap benchmark (b_binary's teacher with 3 Heun steps, b_binary distilled again with one more flag), side
    # by side: each reads the grid and writes its own folders. b_vanilla (trained for the peer's budget, never
    # evaluated) is not a row of the grid, so student_gap refuses it.
    res = tmp_path / "curve_results"
    curve = [python, str(REPO_ROOT / "benchmarks" / "decoding_curve.py"), f"--grid_dir={tmp_path}",
             f"--output_dir={tmp_path / 'decoding'}", "--profile=micro", "--distill_steps=2", "--candidates", "1", "4",
             f"--results_dir={res}"]  # fmt: skip
    gap = [python, str(REPO_ROOT / "benchmarks" / "student_gap.py"), f"--grid_dir={tmp_path}",
           f"--output_dir={tmp_path / 'gap'}", "--profile=micro", "--heun_steps=3", f"--results_dir={res}"]  # fmt: skip
    refused = run_command([*gap, "--distill", "b_vanilla=--policy.ctm_teacher_steps=1"], 300)
    assert refused.returncode == 2 and "b_vanilla is not an evaluated variant" in refused.stderr
    benchmarks = {"decoding_curve": curve, "student_gap": [*gap, "--distill", "b_binary=--policy.ctm_teacher_steps=1"]}
    running = {name: start(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
               for name, command in benchmarks.items()}  # fmt: skip
    for name, proc in running.items():
        done = finish(proc, 600)
        assert done.returncode == 0, f"{name}:\n{done.stdout[-6000:]}"

    payload = json.loads((res / "decoding_curve.json").read_text())
    assert [r["N"] for r in payload["rows"]] == [1, 4]
    plain, decoded = payload["rows"]
    assert plain["difference_vs_plain"] == 0 and plain["latency_ratio"] == 1
    for n, r in zip((1, 4), payload["rows"], strict=True):
        on_disk = results.episode_metrics(
            tmp_path / "decoding" / "evals" / f"student_N{n}" / "eval_info.json", EVAL_SEED
        )
        assert {k: r[k] for k in on_disk} == on_disk and r["n_episodes"] == 2 and r["chunk_ms"] > 0
    diff, ci = results.paired_difference(decoded["max_rewards"], plain["max_rewards"])
    assert decoded["difference_vs_plain"] == pytest.approx(diff) and decoded["difference_ci95"] == pytest.approx(ci)
    assert decoded["latency_ratio"] == pytest.approx(decoded["chunk_ms"] / plain["chunk_ms"])
    assert "--policy.decoding.num_candidates=4" in decoded["eval_command"]
    assert "--policy.stage=distill" in payload["student"]["command"]
    assert (res / "decoding_curve.png").read_bytes().startswith(b"\x89PNG")

    (row,) = json.loads((res / "student_gap.json").read_text())["rows"]
    assert row["variant"] == "b_binary" and row["teacher"]["n_episodes"] == 2
    assert "--policy.teacher_inference_steps=3" in row["teacher"]["eval_command"]
    assert row["student"]["max_rewards"] == summary["rows"][0]["max_rewards"]  # the grid's own N = 1 student
    assert row["teacher_grid"]["max_rewards"] == teacher["max_rewards"]
    new = row["new_students"]["--policy.ctm_teacher_steps=1"]
    assert "--policy.stage=distill" in new["command"] and new["command"].endswith("--policy.ctm_teacher_steps=1")
    assert "--policy.decoding.num_candidates=1" in new["eval_command"]
    assert "runs/b_binary_ctm_teacher_steps=1/" in new["checkpoint"]
    assert "| `--policy.ctm_teacher_steps=1` |" in (res / "student_gap.md").read_text()
