"""`contrastive.good_batch_fraction`: training batches with too few good-labelled rows get good frames drawn in, each
exactly as LeRobot's loader gives it; inference, full batches and unlabelled configs are left alone."""

import logging
import math
import re
import shutil
from pathlib import Path

import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.lerobot_types import TransitionKey
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.processor.converters import batch_to_transition
from torch.utils.data import default_collate

from lerobot_contrastive.data.parquet_columns import read_columns
from lerobot_contrastive.flags import InvalidFlag
from lerobot_contrastive.policy.good_frames import GoodFrameBatchesStep
from tests.conftest import annotated_simulation
from tests.dataset_helpers import relabel_episode
from tests.policy_helpers import make_config
from tests.test_lerobot_integration import run, train_args

REPO = "local/sim_annotated"


@pytest.fixture(scope="module")
def annotated(tmp_path_factory) -> Path:
    """6 annotated demos (k = 1): episode 3 bad, the others good."""
    return annotated_simulation(tmp_path_factory.mktemp("data"), 6, 48)


def built(root: Path, fraction: float = 0.5, repo_id: str = REPO, **contrastive):
    """(config, preprocessor) as lerobot-train builds them for a binary policy with `good_batch_fraction`."""
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    config = make_config(mode="binary", contrastive={"good_batch_fraction": fraction, **contrastive})
    config.input_features = {}  # from the dataset, as make_policy does
    make_policy(config, ds_meta=meta)
    preprocessor, postprocessor = make_pre_post_processors(config, dataset_stats=meta.stats)
    preprocessor.postprocessor = postprocessor  # saved beside it by the checkpoint test
    return config, preprocessor


def loaded_batch(root: Path, config, episode: int, size: int) -> dict:
    """A batch of `size` frames of `episode` as LeRobot's DataLoader collates them."""
    meta = LeRobotDatasetMetadata(REPO, root=root)
    dataset = LeRobotDataset(REPO, root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
    rows = [i for i in range(len(dataset)) if int(dataset.hf_dataset[i]["episode_index"]) == episode][:size]
    return default_collate([dataset[i] for i in rows]), dataset


def labels_by_index(root: Path) -> dict[int, float]:
    columns = read_columns(root, ["index", "quality.label"])
    return dict(zip(columns["index"].reshape(-1).tolist(), columns["quality.label"].reshape(-1).tolist(), strict=True))


def test_a_mostly_bad_batch_gets_good_frames_exactly_as_the_loader_gives_them(annotated):
    config, preprocessor = built(annotated, fraction=0.6)
    step = preprocessor.steps[0]
    assert isinstance(step, GoodFrameBatchesStep), [type(s).__name__ for s in preprocessor.steps]
    batch, dataset = loaded_batch(annotated, config, episode=3, size=10)
    labels = labels_by_index(annotated)
    assert all(labels[i] == 0.0 for i in batch["index"].tolist())  # every loaded row is bad

    not_per_row = torch.arange(7.0)  # longer than the rows replaced, but not a per-row value
    torch.manual_seed(0)
    transition = batch_to_transition(batch)
    out = step({**transition, TransitionKey.COMPLEMENTARY_DATA: {
        **transition[TransitionKey.COMPLEMENTARY_DATA], "timestamp": not_per_row}})  # fmt: skip
    assert torch.equal(out[TransitionKey.COMPLEMENTARY_DATA]["timestamp"], not_per_row)
    index = out[TransitionKey.COMPLEMENTARY_DATA]["index"]
    good = torch.tensor([labels[i] == 1.0 for i in index.tolist()])
    assert good.sum() == math.ceil(0.6 * 10) and index.shape == batch["index"].shape
    for row in range(10):
        expected = dataset[int(index[row])] if good[row] else {k: v[row] for k, v in batch.items()}
        for key in ("observation.state", "observation.environment_state", "action", "action_is_pad"):
            got = out[TransitionKey.ACTION][row] if key == "action" else (
                out[TransitionKey.OBSERVATION].get(key, out[TransitionKey.COMPLEMENTARY_DATA].get(key)))[row]  # fmt: skip
            assert torch.equal(got, expected[key]), (row, key)
        assert out[TransitionKey.COMPLEMENTARY_DATA]["task"][row] == expected["task"]
    # The whole preprocessor labels the drawn rows by their frame index.
    torch.manual_seed(0)
    assert preprocessor(dict(batch))["quality.label"].sum() == math.ceil(0.6 * 10)


def test_the_added_good_share_follows_how_scarce_good_frames_are(annotated, tmp_path):
    root = tmp_path / "scarce"
    shutil.copytree(annotated, root)
    for episode in (0, 1, 2, 4):  # one good demo of six left
        relabel_episode(root, episode, 0.0)
    shutil.rmtree(root / "meta/quality")  # relabelled by hand: no annotation record describes it
    labels = labels_by_index(root)
    share = sum(v == 1.0 for v in labels.values()) / len(labels)
    assert 0.1 < share < 0.25
    config, preprocessor = built(root, fraction=0.5, good_batch_adds_good_share=True)
    step = preprocessor.steps[0]
    assert step.fraction == pytest.approx(0.5 + share)
    batch, _ = loaded_batch(root, config, episode=3, size=12)
    out = step(batch_to_transition(batch))
    index = out[TransitionKey.COMPLEMENTARY_DATA]["index"].tolist()
    assert sum(labels[i] == 1.0 for i in index) == math.ceil((0.5 + share) * 12)
    # With most frames good the share is capped: a few bad rows stay in every batch.
    _, plentiful = built(annotated, fraction=0.5, good_batch_adds_good_share=True)
    assert plentiful.steps[0].fraction == pytest.approx(0.95)


def test_full_batches_and_inference_pass_unchanged(annotated):
    config, preprocessor = built(annotated, fraction=0.3)
    step = preprocessor.steps[0]
    batch, _ = loaded_batch(annotated, config, episode=1, size=6)  # all good
    transition = batch_to_transition(batch)
    assert step(transition) is transition
    inference = batch_to_transition({k: v for k, v in batch.items() if k.startswith("observation.")})
    assert step(inference) is inference


def test_a_batch_loaded_without_the_policys_chunks_stops_with_the_reason(annotated):
    config, preprocessor = built(annotated, fraction=0.6)
    meta = LeRobotDatasetMetadata(REPO, root=annotated)
    dataset = LeRobotDataset(REPO, root=annotated)  # no delta timestamps: one action per frame, not a chunk
    bad = [i for i in range(len(dataset)) if int(dataset.hf_dataset[i]["episode_index"]) == 3][:4]
    batch = default_collate([dataset[i] for i in bad])
    assert batch["action"].shape[1:] == (meta.features["action"]["shape"][0],)
    with pytest.raises(ValueError, match=r"good_frame_batches: a loaded row of shape .* delta timestamps"):
        preprocessor.steps[0](batch_to_transition(batch))


def test_the_saved_step_keeps_its_frames_for_evaluation_and_follows_another_training_dataset(annotated, tmp_path,
                                                                                             caplog):  # fmt: skip
    config, preprocessor = built(annotated)
    policy = make_policy(config, ds_meta=LeRobotDatasetMetadata(REPO, root=annotated))
    for part in (policy, preprocessor, preprocessor.postprocessor):
        part.save_pretrained(tmp_path / "ckpt")
    saved = preprocessor.steps[0].good_index
    evaluation, _ = make_pre_post_processors(PreTrainedConfig.from_pretrained(tmp_path / "ckpt"),
                                             pretrained_path=str(tmp_path / "ckpt"))  # fmt: skip
    assert torch.equal(evaluation.steps[0].good_index, saved)

    other = tmp_path / "relabelled"  # the same frames with episode 1 bad too: another table
    shutil.copytree(annotated, other)
    relabel_episode(other, 1, 0.0)
    shutil.rmtree(other / "meta/quality")  # the annotation record no longer describes it (label_checks)
    loaded = PreTrainedConfig.from_pretrained(tmp_path / "ckpt")
    loaded.pretrained_path = tmp_path / "ckpt"
    meta = LeRobotDatasetMetadata(REPO, root=other)
    make_policy(loaded, ds_meta=meta)
    with caplog.at_level(logging.WARNING):
        training, _ = make_pre_post_processors(loaded, pretrained_path=str(tmp_path / "ckpt"), dataset_stats=meta.stats)
    step = training.steps[0]
    assert "now drawn from the training dataset" in caplog.text and step.root == str(other)
    assert step.good_index.numel() < saved.numel()


def test_a_dataset_without_good_frames_stops_with_the_reason(annotated, tmp_path):
    root = tmp_path / "all_bad"
    shutil.copytree(annotated, root)
    meta = LeRobotDatasetMetadata(REPO, root=root)
    for episode in range(meta.total_episodes):
        relabel_episode(root, episode, 0.0)
    config = make_config(mode="binary", contrastive={"good_batch_fraction": 0.5})
    with pytest.raises(ValueError, match="draws good-labelled frames, and the dataset at .* has none"):
        GoodFrameBatchesStep.from_dataset(meta, config)


@pytest.mark.parametrize(("mode", "contrastive", "message"), [
    ("binary", {"good_batch_fraction": 1.0}, "a number in \\[0, 1\\)"),
    ("off", {"good_batch_fraction": 0.5}, "0 without labels"),
    ("binary", {"good_batch_fraction": 0.0, "good_batch_adds_good_share": True},
     "false unless --policy.contrastive.good_batch_fraction > 0"),
])  # fmt: skip
def test_config_rejects_a_fraction_it_cannot_use(mode, contrastive, message):
    with pytest.raises(InvalidFlag, match=message):
        make_config(mode=mode, contrastive=contrastive)


def test_lerobot_train_draws_good_frames_into_its_batches(annotated, tmp_path, script_server):
    """Stock lerobot-train with the flag: the step is built, trains, and is saved with the checkpoint."""
    log = run("lerobot-train", *train_args(annotated, tmp_path / "run", "--steps=3", "--save_freq=3",
                                           "--policy.push_to_hub=false", "--policy.contrastive.mode=binary",
                                           "--policy.contrastive.good_batch_fraction=0.9"),
              bin_dir=script_server.bin)  # fmt: skip
    assert re.search(r"good_frame_batches: \d+ good-labelled frames of \d+; at least 90 % of each training batch", log)
    saved = tmp_path / "run/checkpoints/last/pretrained_model/policy_preprocessor.json"
    assert '"registry_name": "good_frame_batches"' in saved.read_text()
