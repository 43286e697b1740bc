"""An image dataset in the hub's lerobot/pusht_image schema: annotate, lerobot-train both stages, lerobot-eval.

Tiny data made in gym-pusht (4 episodes x 24 frames of 96x96 pixels, crop 84), no ../shared data needed.
"""

import json

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from safetensors import safe_open

from lerobot_contrastive.annotation.annotate import annotate_dataset
from lerobot_contrastive.annotation.pose_from_image import fit_block_pose
from lerobot_contrastive.pusht import SUCCESS_COVERAGE, alignment_error_deg, goal_coverage
from lerobot_contrastive.data.simulated import simulate_episodes
from lerobot_contrastive.data.zarr_import import write_pusht_dataset
from tests.test_lerobot_integration import SMALL, check_eval_info, run

IMAGE_FLAGS = ["--policy.spatial_softmax_num_keypoints=8", "--batch_size=4", "--policy.contrastive.mode=binary",
               "--policy.push_to_hub=false"]  # fmt: skip


@pytest.fixture(scope="module")
def image_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("images")
    episodes = simulate_episodes(4, 24, seed=0, images=True)
    write_pusht_dataset(episodes, "local/sim_image", root / "raw", schema="image")
    # k = 0.5: the default labels these four scripted demos (coverage within 0.3 % of each other) all good, which
    # the binary mode of the training test refuses; a tighter threshold labels the best one good, the rest bad.
    with pytest.warns(UserWarning, match="alignment is unavailable"):
        result = annotate_dataset("local/sim_image", root / "raw", "local/sim_image_annotated", root / "annotated",
                                  k=0.5)  # fmt: skip
    return root, episodes, result


def test_annotating_an_image_dataset_scores_coverage_from_the_reward(image_dataset):
    root, episodes, result = image_dataset
    table = result.episodes.sort_values("episode_index")
    assert "source: next.reward" in result.summary
    # The last frame's next.reward is its own coverage / 0.95 (clipped at 1), so coverage below the success
    # threshold is recovered exactly; the alignment term is lost (NaN, counted as perfect).
    exact = goal_coverage(np.stack([ep.states[-1, 2:] for ep in episodes]))
    np.testing.assert_allclose(table["coverage"], np.minimum(exact, SUCCESS_COVERAGE), atol=1e-6)
    assert table["alignment_deg"].isna().all()
    annotated = LeRobotDataset("local/sim_image_annotated", root=root / "annotated")
    item = annotated[30]
    assert tuple(item["observation.image"].shape) == (3, 96, 96) and "quality.label" in item


def test_block_pose_recovered_from_the_frames_scores_like_the_exact_pose(image_dataset, tmp_path):
    root, episodes, _ = image_dataset
    result = annotate_dataset("local/sim_image", root / "raw", "local/sim_image_posed", tmp_path / "posed",
                              pose_from_images=True)  # fmt: skip
    assert "source: block pose fitted to the frames" in result.summary
    table = result.episodes.sort_values("episode_index")
    last = np.stack([ep.states[-1, 2:] for ep in episodes])
    exact_alignment = alignment_error_deg(last[:, 2])
    exact_coverage = goal_coverage(last)
    np.testing.assert_allclose(table["alignment_deg"], exact_alignment, atol=0.5)  # degrees
    np.testing.assert_allclose(table["coverage"], exact_coverage, atol=0.01)


def test_pose_fit_names_a_frame_without_the_block():
    with pytest.raises(ValueError, match="no block-coloured pixels"):
        fit_block_pose(np.full((96, 96, 3), 255, np.uint8), [100.0, 100.0])


@pytest.mark.slow
def test_image_dataset_trains_both_stages_and_evaluates_on_pixels(image_dataset, tmp_path, script_server):
    """The scripts as forks of a process that imported them (tests/script_server.py); the state-input policy through
    the installed scripts: tests/test_lerobot_integration.py."""
    root, scripts = image_dataset[0], script_server.bin
    dataset = ["--dataset.repo_id=local/sim_image_annotated", f"--dataset.root={root / 'annotated'}"]
    common = ["--policy.type=contrastive_consistency", *dataset, *SMALL, *IMAGE_FLAGS, "--steps=2", "--save_freq=2"]
    log = run("lerobot-train", *common, f"--output_dir={tmp_path / 'teacher'}", bin_dir=scripts)
    assert "dsm_loss" in log
    teacher = tmp_path / "teacher/checkpoints/last/pretrained_model"
    log = run("lerobot-train", *common, f"--output_dir={tmp_path / 'distill'}", "--policy.stage=distill",
              f"--policy.teacher_path={teacher}", bin_dir=scripts)  # fmt: skip
    assert "ctm_loss" in log
    student = tmp_path / "distill/checkpoints/last/pretrained_model"
    with safe_open(str(student / "model.safetensors"), "pt") as f:
        modules = {key.split(".")[1] for key in f.keys()}  # noqa: SIM118 - safe_open has no __iter__; after "model."
    assert "observation_encoder" in modules and "ema_observation_encoder" not in modules  # one, frozen encoder
    config = json.loads((student / "config.json").read_text())
    assert config["input_features"]["observation.image"]["shape"] == [3, 96, 96]
    # lerobot-eval's default Push-T observations (obs_type=pixels_agent_pos).
    run("lerobot-eval", f"--policy.path={student}", "--env.type=pusht", "--env.episode_length=30",
        "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.device=cpu",
        "--policy.decoding.num_candidates=4", f"--output_dir={tmp_path / 'eval'}", bin_dir=scripts)  # fmt: skip
    check_eval_info(tmp_path / "eval" / "eval_info.json", n_episodes=1, seed=1000, max_steps=30)  # lerobot's seed
