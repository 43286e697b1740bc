"""Both training stages under `accelerate launch --multi_gpu --num_processes=2 lerobot-train` (CPU processes, gloo)."""

import math
import re

import pytest

from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy
from tests.test_distributed import free_port
from tests.test_lerobot_integration import BIN, annotated, run, train_args  # noqa: F401  (annotated: a fixture)

BATCH = 8  # per process (SMALL in test_lerobot_integration)


def launch(*args: str) -> str:
    return run("accelerate", "launch", "--multi_gpu", "--num_processes=2", f"--main_process_port={free_port()}",
               str(BIN / "lerobot-train"), *args)  # fmt: skip


def first_critic_loss(log: str) -> float:
    return float(re.search(r"step:1 .*?critic_loss:([0-9.]+)", log).group(1))


@pytest.mark.slow
def test_two_processes_train_both_stages_with_negatives_from_both(annotated, tmp_path):  # noqa: F811
    common = ("--steps=3", "--save_freq=3", "--policy.contrastive.mode=binary", "--policy.contrastive.contrast=both",
              "--policy.push_to_hub=false")  # fmt: skip
    log = launch(*train_args(annotated, tmp_path / "teacher", *common))
    assert f"Effective batch size: {BATCH} x 2 = {2 * BATCH}" in log
    # An untrained critic scores all candidates alike, so its loss starts at ~log(#candidates): 2 * B chunks
    # (both processes' batches), not B.
    loss = first_critic_loss(log)
    assert abs(loss - math.log(2 * BATCH)) < abs(loss - math.log(BATCH)), loss

    teacher = tmp_path / "teacher/checkpoints/last/pretrained_model"
    log = launch(*train_args(annotated, tmp_path / "distill", *common, "--policy.stage=distill",
                             f"--policy.teacher_path={teacher}"))  # fmt: skip
    assert "ctm_loss" in log and "step:3" in log.replace(" ", "")
    policy = ContrastiveConsistencyPolicy.from_pretrained(tmp_path / "distill/checkpoints/last/pretrained_model")
    assert policy.config.stage == "distill" and policy.model.ema_updates.item() == 3 + 3  # the teacher's, then its own
