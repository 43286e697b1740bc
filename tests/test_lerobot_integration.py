"""The plugin through stock LeRobot console scripts: both training stages, resume, eval (hub: test_hub.py; discovery:
test_clean_start.py). The resume starts the installed lerobot-train; the two trainings it starts from and the
evaluation (with LeRobot's async envs, whose workers start fresh) are forks of the script server
(tests/script_server.py).

Runs on a tiny dataset made on the fly in gym-pusht (no ../shared data needed).
"""

import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_contrastive.annotation.processor_step import ConsensusAnnotationStep
from lerobot_contrastive_harness.experiments.results import episode_metrics
from tests.dataset_helpers import relabel_episode
from tests.conftest import REPO_ROOT, annotated_simulation
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy
from tests.policy_helpers import make_batch, make_policy
from tests.processes import check_run

BIN = Path(sys.executable).parent
SMALL = ["--policy.down_dims=[16,32]", "--policy.diffusion_step_embed_dim=16", "--policy.n_groups=4",
         "--policy.noise_samples_per_item=2", "--policy.device=cpu", "--batch_size=8", "--num_workers=0",
         "--wandb.enable=false", "--log_freq=1"]  # fmt: skip


def run(script: str, *args: str, env: dict | None = None, timeout: float = 300, bin_dir: Path = BIN) -> str:
    """Runs an installed console script (of `bin_dir`: the script server's runs it as a fork, tests/script_server.py);
    returns its combined output, failing the test with it on error. Past `timeout` seconds (a hang, not a busy
    machine) the script's whole process group is killed (`accelerate launch` workers included, which would otherwise
    keep the cores) and the test fails with the output so far."""
    full_env = os.environ | {"HF_HUB_OFFLINE": "1"} | (env or {})
    return check_run([str(bin_dir / script), *args], timeout, env=full_env).stdout


@pytest.mark.parametrize("own_session", [False, True], ids=["in_its_group", "in_a_session_of_its_own"])
def test_a_hung_script_fails_with_its_output_and_leaves_no_process(tmp_path, own_session):
    """A grandchild in a session of its own (as torch's elastic agent starts each rank) holds the output pipe: it is
    killed too, or reading the output would never end."""
    pid_file = tmp_path / "child.pid"
    code = (f"import subprocess, time; p = subprocess.Popen(['sleep', '120'], start_new_session={own_session}); "
            f"open({str(pid_file)!r}, 'w').write(str(p.pid)); print('started', flush=True); time.sleep(120)")  # fmt: skip
    with pytest.raises(pytest.fail.Exception, match=r"(?s)hung past 3 s.*started"):
        run("python", "-c", code, timeout=3)
    child = int(pid_file.read_text())
    time.sleep(0.2)
    status = Path(f"/proc/{child}/status")
    assert not status.exists() or "zombie" in status.read_text()


@pytest.fixture(scope="module")
def annotated(tmp_path_factory) -> Path:
    return annotated_simulation(tmp_path_factory.mktemp("data"), 6, 48)


def train_args(dataset: Path, out: Path, *extra: str) -> list[str]:
    return ["--policy.type=contrastive_consistency", "--dataset.repo_id=local/sim_annotated",
            f"--dataset.root={dataset}", f"--output_dir={out}", *SMALL, *extra]  # fmt: skip


@pytest.fixture(scope="module")
def trained(annotated, tmp_path_factory, script_server) -> Path:
    """Teacher (4 steps) then distill (4 steps) through lerobot-train, contrastive binary mode: forks of the script
    server (tests/script_server.py); the resume below starts the installed script."""
    out, scripts = tmp_path_factory.mktemp("runs"), script_server.bin
    log = run("lerobot-train", *train_args(annotated, out / "teacher", "--steps=4", "--save_freq=4",
              "--policy.contrastive.mode=binary", "--policy.push_to_hub=false"), bin_dir=scripts)  # fmt: skip
    assert "dsm_loss" in log and "generator_contrast_loss" in log and "reward_bad" in log
    teacher = out / "teacher/checkpoints/last/pretrained_model"
    log = run("lerobot-train", *train_args(annotated, out / "distill", "--steps=4", "--save_freq=2",
              "--policy.contrastive.mode=binary", "--policy.stage=distill", f"--policy.teacher_path={teacher}",
              "--policy.push_to_hub=false"), bin_dir=scripts)  # fmt: skip
    assert "ctm_loss" in log
    return out


def test_both_stages_train_and_the_checkpoint_loads(trained):
    model = trained / "distill/checkpoints/last/pretrained_model"
    policy = ContrastiveConsistencyPolicy.from_pretrained(model)
    # The student's EMA continues the teacher's 4 updates (its decay warm-up does not restart), then 4 of its own.
    assert policy.config.stage == "distill" and policy.model.ema_updates.item() == 8
    preprocessor = json.loads((model / "policy_preprocessor.json").read_text())
    assert any(step.get("registry_name") == "consensus_annotation" for step in preprocessor["steps"])


def test_resume_continues_from_the_last_checkpoint(trained):
    config = trained / "distill/checkpoints/last/pretrained_model/train_config.json"
    log = run("lerobot-train", f"--config_path={config}", "--resume=true", "--steps=6")
    assert "step:6" in log.replace(" ", "")
    policy = ContrastiveConsistencyPolicy.from_pretrained(trained / "distill/checkpoints/last/pretrained_model")
    assert policy.model.ema_updates.item() == 4 + 6  # the teacher's 4 updates, then 6 distill steps


def check_eval_info(path: Path, n_episodes: int, seed: int, max_steps: int) -> dict:
    """lerobot-eval's eval_info.json read as the grid reads it (`results.episode_metrics` with start `seed`):
    `n_episodes` episodes of at most `max_steps` steps, whose aggregates are the means of the per-episode values."""
    info = json.loads(path.read_text())
    metrics = episode_metrics(path, seed)
    (task,) = info["per_task"]
    rewards, sums = np.array(metrics["max_rewards"]), np.array(task["metrics"]["sum_rewards"])
    assert metrics["n_episodes"] == info["overall"]["n_episodes"] == len(sums) == n_episodes
    assert info["overall"]["avg_max_reward"] == pytest.approx(metrics["avg_max_reward"]) == rewards.mean()
    assert info["overall"]["pc_success"] == pytest.approx(metrics["pc_success"])
    # gym-pusht's reward is the goal coverage / 0.95 clipped to [0, 1]; success is coverage above 0.95.
    assert ((0 <= rewards) & (rewards <= 1)).all() and all(
        r == 1 for r, s in zip(rewards, metrics["successes"], strict=True) if s
    )
    assert (rewards <= sums + 1e-9).all() and (sums <= max_steps * rewards + 1e-9).all()  # one reward per step
    return metrics


def test_lerobot_eval_runs_two_pusht_episodes_with_contrastive_decoding(trained, tmp_path, script_server):
    """LeRobot's async envs (its default): their forkserver starts a fresh python that imports LeRobot, though the
    lerobot-eval that starts it is a fork of the script server (tests/script_server.py)."""
    run("lerobot-eval", f"--policy.path={trained / 'distill/checkpoints/last/pretrained_model'}",
        "--env.type=pusht", "--env.obs_type=environment_state_agent_pos", "--eval.n_episodes=2",
        "--eval.batch_size=2", "--policy.device=cpu", "--seed=500", "--env.episode_length=60",
        "--policy.decoding.num_candidates=4", f"--output_dir={tmp_path}", bin_dir=script_server.bin)  # fmt: skip
    check_eval_info(tmp_path / "eval_info.json", n_episodes=2, seed=500, max_steps=60)


def test_a_label_flipped_in_the_dataset_changes_the_loss(annotated, tmp_path):
    flipped = tmp_path / "flipped"
    shutil.copytree(annotated, flipped)
    table = relabel_episode(flipped, 0)  # episode 0's labels flipped
    first = table.column("episode_index").to_pylist().index(0)

    index = table.column("index").to_pylist()[first : first + 4]
    batch = make_batch(4) | {"index": torch.tensor(index)}
    policy = make_policy(mode="binary")
    losses = []
    for root in (annotated, flipped):
        step = ConsensusAnnotationStep.from_dataset_root(root)
        transition = step({"complementary_data": {"index": batch["index"]}, "action": batch["action"]})
        torch.manual_seed(0)
        losses.append(policy.forward(batch | transition["complementary_data"])[0])
    assert not torch.allclose(losses[0], losses[1])


def test_label_effect_of_a_label_conditioned_teacher(trained, annotated, tmp_path):
    """benchmarks/label_effect.py on the binary teacher: the two conditions give different chunks from the same
    noise (a label-conditioned network that ignored its label would give 0), and the report names both classes."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("label_effect", REPO_ROOT / "benchmarks" / "label_effect.py")
    label_effect = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(label_effect)
    (name, teacher), _ = label_effect.checkpoints("t", trained)
    positions, labels = label_effect.frames(annotated, 8, seed=0)
    assert set(labels.tolist()) == {0, 1}
    m = label_effect.measure(teacher, "local/sim_annotated", annotated, positions, seed=0)
    assert m["label_conditioned"] and m["label_effect"].shape == (len(positions),)
    assert (m["label_effect"] > 0).all() and (m["noise_spread"] > 0).all()
    report = label_effect.summarise(m, labels)
    assert report["bad_frames"]["frames"] == int((labels == 0).sum()) and report["good_frames"]["effect_over_spread"] > 0
    # A mask that hides every step but the first gives that step's RMS.
    diff = torch.zeros(1, 4, 2)
    diff[0, 0] = 3.0
    assert label_effect.rms(diff, torch.tensor([[1.0, 0, 0, 0]]))[0] == pytest.approx(3.0)
