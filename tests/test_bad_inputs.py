"""Bad inputs end the run with a one-line reason and lose nothing.

Each case runs the real console scripts (lerobot-train, lerobot-edit-dataset, hf) on a tiny dataset made in gym-pusht
and checks that the last line of the output names the problem and the fix, that the run stopped before any training
step where the input is at fault, and that every file of the input dataset and checkpoint is byte for byte as it was.
lerobot-train and lerobot-edit-dataset run as forks of a process that imported them (tests/script_server.py), the
interrupted pushes as the installed scripts (the fake Hub's sitecustomize must be imported at their start).
"""

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.datasets.dataset_tools import delete_episodes, remove_feature
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_contrastive.annotation import label_checks
from lerobot_contrastive.data.simulated import simulate_episodes
from lerobot_contrastive.data.zarr_import import write_pusht_dataset
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy
from tests.conftest import REPO_ROOT, annotated_simulation
from tests.dataset_helpers import relabel_episode
from tests.fake_hub.server import FakeHub, install_client
from tests.policy_helpers import make_config
from tests.processes import check_run, run_command
from tests.test_lerobot_integration import BIN, SMALL, train_args

FAKE_HUB = Path(__file__).parent / "fake_hub"
HUB_NO_WAIT = Path(__file__).parent / "hub_no_wait"


def tree_hash(folder: Path) -> dict[str, str]:
    """sha256 of every file under `folder`, by relative path."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def last_line(script: str, *args: str, env: dict | None = None, bin_dir: Path = BIN) -> str:
    """Runs a console script of `bin_dir` that must fail; its last non-empty output line (stdout and stderr
    together)."""
    full_env = os.environ | {"HF_HUB_OFFLINE": "1"} | (env or {})
    proc = run_command([str(bin_dir / script), *args], 300, merge_stderr=True, env=full_env)
    assert proc.returncode != 0, f"{script} succeeded:\n{proc.stdout[-3000:]}"
    line = [line for line in proc.stdout.splitlines() if line.strip()][-1]
    print(line)  # shown with pytest -rA
    return line


@pytest.fixture
def train_fails(script_server):
    """`train_fails(dataset, out, *extra, repo_id=..., recipe=None)`: lerobot-train on `dataset` (with the small test
    network, or from the config file `recipe`) that must stop before its first step: its last line; nothing changed
    in the dataset and no checkpoint written. The script is a fork of a process that imported it (the script server,
    tests/script_server.py): what it prints and leaves is lerobot-train's own."""

    def fails(dataset: Path, out: Path, *extra: str, repo_id: str = "local/sim_annotated", recipe=None) -> str:
        before = tree_hash(dataset)
        common = ["--steps=2", "--policy.push_to_hub=false", *extra]
        if recipe is None:
            args = [a if not a.startswith("--dataset.repo_id=") else f"--dataset.repo_id={repo_id}"
                    for a in train_args(dataset, out, *common)]  # fmt: skip
        else:
            args = [f"--config_path={recipe}", f"--dataset.repo_id={repo_id}", f"--dataset.root={dataset}",
                    f"--output_dir={out}", *SMALL, *common]  # fmt: skip
        line = last_line("lerobot-train", *args, bin_dir=script_server.bin)
        assert tree_hash(dataset) == before
        assert not (out / "checkpoints").exists()
        return line

    return fails


@pytest.fixture(scope="module")
def annotated(tmp_path_factory) -> Path:
    """6 annotated demos (k = 1): episode 3 bad, the others good."""
    return annotated_simulation(tmp_path_factory.mktemp("data"), 6, 48)


def kept(annotated: Path, drop: list[int], root: Path) -> Path:
    """`annotated` without the episodes `drop`, as lerobot-edit-dataset's delete_episodes writes it."""
    delete_episodes(LeRobotDataset("local/sim_annotated", root=annotated), drop, output_dir=root,
                    repo_id="local/sim_annotated")  # fmt: skip
    return root


# ------------------------------------------------------------------------------ labels all of one class
@pytest.mark.slow
@pytest.mark.parametrize(
    ("drop", "mode", "counts", "side"),
    # Continuous mode reads quality.score: episodes 0 (labelled good, score 0.3) and 3 (score 0) are both below 0.5.
    [([3], "binary", "5 good, 0 bad by `quality.label`", "good"),
     ([1, 2, 4, 5], "continuous", "0 good, 2 bad by `quality.score`", "bad")],
    ids=["all_good_binary", "all_bad_continuous"],
)  # fmt: skip
def test_labels_all_of_one_class_stop_training_with_the_counts(annotated, tmp_path, train_fails, drop, mode, counts,
                                                              side):  # fmt: skip
    dataset = kept(annotated, drop, tmp_path / "one_class")
    line = train_fails(dataset, tmp_path / "run", f"--policy.contrastive.mode={mode}")
    assert line.startswith("ValueError: ") and f"are {side} ({counts} >= 0.5)" in line, line
    assert "annotate its unannotated source again" in line and "lerobot-contrastive-annotate" in line
    assert ("--statistic=" if mode == "binary" else "--policy.contrastive.score_feature") in line
    assert "--policy.contrastive.mode=off" in line


# ------------------------------------------------------------------------------ a record of other episodes
@pytest.mark.slow
def test_an_annotation_record_copied_onto_an_edited_dataset_stops_training(annotated, tmp_path, script_server,
                                                                           train_fails):  # fmt: skip
    """lerobot-edit-dataset keeps the per-frame labels with their frames but writes no meta/quality/; the record
    copied back from the unedited dataset labels 6 episodes of a dataset that has 4."""
    edited = tmp_path / "edited"
    check_run([str(script_server.bin / "lerobot-edit-dataset"), "--repo_id=local/sim_annotated", f"--root={annotated}",
        "--new_repo_id=local/sim_edited", f"--new_root={edited}", "--operation.type=delete_episodes",
        "--operation.episode_indices=[0,1]"], 300)  # fmt: skip
    assert not (edited / "meta/quality").exists()
    shutil.copytree(annotated / "meta/quality", edited / "meta/quality")
    line = train_fails(edited, tmp_path / "run", "--policy.contrastive.mode=binary", repo_id="local/sim_edited")
    assert line.startswith("ValueError: the annotation record ") and str(edited) in line, line
    assert "labels 6 episodes (0..5), the dataset has 4 (0..3)" in line
    # The fix: the good episodes by the per-frame labels (old 2, 4, 5 are now 0, 2, 3), or annotate again.
    assert "delete " in line and "--dataset.episodes=[0,2,3]" in line and "lerobot-contrastive-annotate" in line


def test_an_annotation_record_of_other_labels_is_an_error_naming_the_episodes(annotated, tmp_path):
    """Same episodes, other labels (a quality folder of another dataset): the episodes that differ are named."""
    other = tmp_path / "other"
    shutil.copytree(annotated, other)
    relabel_episode(other, 0, 0.0)  # episode 0: good in the record, bad here
    before = tree_hash(other)
    with pytest.raises(ValueError) as info:
        label_checks.check_quality_record(other)
    message = str(info.value)
    print(message)
    assert "\n" not in message and "labels 5 of 6 episodes good" in message, message
    assert "per-frame quality.label 4; they differ on episodes [0]" in message
    assert "--dataset.episodes=[1,2,4,5]" in message
    assert tree_hash(other) == before
    label_checks.check_quality_record(annotated)  # its own record: fine


# --------------------------------------------------------------------- image-only data, state-only recipe
@pytest.mark.slow
def test_a_state_only_recipe_on_an_image_only_dataset_names_the_missing_features(annotated, tmp_path, train_fails):
    """A recipe whose input features are fixed to a state dataset's (as in a state run's train_config.json) on a
    dataset of cameras only: stopped before the first step (it used to be `KeyError: 'observation.state'` there)."""
    write_pusht_dataset(simulate_episodes(2, 16, seed=0, images=True), "local/sim_image", tmp_path / "image",
                        schema="image")  # fmt: skip
    cameras = tmp_path / "cameras"
    remove_feature(LeRobotDataset("local/sim_image", root=tmp_path / "image"), ["observation.state"],
                   output_dir=cameras, repo_id="local/sim_cameras")  # fmt: skip
    recipe = json.loads((REPO_ROOT / "configs/pusht_cpu_b_vanilla_teacher.json").read_text())
    state = LeRobotDataset("local/sim_annotated", root=annotated).meta.features
    recipe["policy"]["input_features"] = {
        key: {"type": kind, "shape": list(state[key]["shape"])}
        for key, kind in (("observation.state", "STATE"), ("observation.environment_state", "ENV"))
    }
    (tmp_path / "state_recipe.json").write_text(json.dumps(recipe))
    line = train_fails(cameras, tmp_path / "run", repo_id="local/sim_cameras", recipe=tmp_path / "state_recipe.json")
    assert line.startswith("ValueError: The policy's config reads ") and str(cameras) in line, line
    assert "lacks `observation.environment_state`, `observation.state`" in line and "`observation.image`" in line
    assert "`policy.input_features`" in line and "without them" in line


# ----------------------------------------------------------------------------- episodes that do not exist
@pytest.mark.slow
def test_dataset_episodes_the_dataset_does_not_have_stop_before_the_hub_is_asked(annotated, tmp_path, train_fails):
    line = train_fails(annotated, tmp_path / "run", "--dataset.episodes=[0,6,99]")
    assert line.startswith("ValueError: --dataset.episodes names episodes [6, 99]") and str(annotated) in line, line
    assert "its 6 episodes are 0..5" in line and "huggingface.co" not in line


# ------------------------------------------------------------------------ a teacher of another action size
@pytest.mark.slow
def test_a_teacher_of_another_action_dimension_names_action_and_both_shapes(annotated, tmp_path, train_fails):
    config = make_config(stage="teacher")  # the student's architecture (SMALL) and inputs, a 3-d action
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (3,))}
    teacher = tmp_path / "teacher"
    ContrastiveConsistencyPolicy(config).save_pretrained(teacher)
    before = tree_hash(teacher)
    line = train_fails(annotated, tmp_path / "run", "--policy.stage=distill", f"--policy.teacher_path={teacher}")
    assert line.startswith(f"ValueError: Teacher at {teacher} does not match this policy"), line
    assert "feature action: teacher (3,) vs student (2,)" in line and "--policy.teacher_path=" in line
    assert tree_hash(teacher) == before


# ------------------------------------------------------------------------------- an interrupted Hub push
@pytest.mark.slow
@pytest.mark.parametrize("how", ["500", "drop"])
def test_an_interrupted_push_fails_on_one_line_and_keeps_the_checkpoint(annotated, tmp_path, monkeypatch, how):
    """lerobot-train saves its last checkpoint, then pushes; the Hub fails the upload's commit (an error answer, or
    the connection dropped). The checkpoint loads, and the command the error gives pushes it, loadable by repo id."""
    with FakeHub() as hub:
        # huggingface_hub's retries without their waits (tests/hub_no_wait), then the fake Hub's client.
        path = os.pathsep.join([str(HUB_NO_WAIT), str(FAKE_HUB), str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])
        env = hub.env() | {"PYTHONPATH": path, "HF_HOME": str(tmp_path / "hf"), "HF_LEROBOT_HOME": str(tmp_path / "lr")}
        before = tree_hash(annotated)
        hub.fail("commit", how)  # every attempt: huggingface_hub's 5 retries fail too
        out = tmp_path / "run"
        line = last_line("lerobot-train", *train_args(annotated, out, "--steps=2", "--save_freq=2",
                         "--policy.push_to_hub=true", "--policy.repo_id=me/interrupted"), env=env)  # fmt: skip
        checkpoint = out / "checkpoints/last/pretrained_model"
        assert line.startswith("RuntimeError: Pushing the policy to the Hub repo me/interrupted failed ("), line
        assert f"the run's last checkpoint is complete in {checkpoint}" in line
        command = f"hf upload me/interrupted {checkpoint}"
        assert f"`{command}`" in line
        commits = [r for r in hub.requests if r.endswith("/commit/main")]
        assert commits == ["POST /api/models/me/interrupted/commit/main"] * 6  # the first try and 5 retries failed
        assert "model.safetensors" not in hub.files("me/interrupted")  # nothing half-pushed
        hub.failures.clear()  # the Hub answers again
        assert tree_hash(annotated) == before
        assert {"config.json", "model.safetensors", "train_config.json", "policy_preprocessor.json",
                "policy_postprocessor.json"} <= {p.name for p in checkpoint.iterdir()}  # fmt: skip
        assert (out / "checkpoints/last/training_state").is_dir()
        policy = ContrastiveConsistencyPolicy.from_pretrained(checkpoint)
        assert policy.model.ema_updates.item() == 2

        proc = run_command([str(BIN / "hf"), *command.split()[1:]], 120, merge_stderr=True, env=os.environ | env)
        assert proc.returncode == 0, proc.stdout[-3000:]
        pushed = hub.files("me/interrupted")
        assert pushed["model.safetensors"] == (checkpoint / "model.safetensors").read_bytes()
        hub.patch_client(monkeypatch)  # this process reads it back by repo id
        monkeypatch.setattr("huggingface_hub.constants.HF_HUB_CACHE", str(tmp_path / "hf_cache"))
        try:
            by_repo_id = ContrastiveConsistencyPolicy.from_pretrained("me/interrupted")
        finally:
            install_client(None)
        for a, b in zip(by_repo_id.state_dict().values(), policy.state_dict().values(), strict=True):
            assert torch.equal(a, b)
