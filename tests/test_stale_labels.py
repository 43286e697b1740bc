"""A checkpoint's quality table never labels another dataset, nor does its index of same-state negatives serve
another dataset's chunks: rebuilt from the training dataset, or a clear stop.

Loads checkpoints with LeRobot's own `make_policy` and `make_pre_post_processors`, the calls lerobot-train makes
for `--policy.path=<checkpoint>` (and `--resume`).
"""

import logging
from pathlib import Path

import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.processor import PolicyProcessorPipeline

from lerobot_contrastive.annotation.annotate import annotate_dataset
from lerobot_contrastive.annotation.processor_step import ConsensusAnnotationStep
from lerobot_contrastive.data.simulated import simulate_episodes
from lerobot_contrastive.data.zarr_import import write_pusht_dataset
from lerobot_contrastive.policy.negatives import NearestBadChunksStep
from lerobot_contrastive.policy.processor_contrastive_consistency import make_negatives_step


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> dict[str, Path]:
    """Two annotated datasets whose frame indices overlap (both start at 0) and one without labels. k = 1: each has
    good and bad demos, which the binary mode needs (an error at the start of training otherwise)."""
    root = tmp_path_factory.mktemp("data")
    write_pusht_dataset(simulate_episodes(3, 30, seed=0), "local/a_raw", root / "a_raw")
    annotate_dataset("local/a_raw", root / "a_raw", "local/a", root / "a", k=1.0)
    write_pusht_dataset(simulate_episodes(4, 25, seed=1), "local/b_raw", root / "b_raw")
    annotate_dataset("local/b_raw", root / "b_raw", "local/b", root / "b", k=1.0)
    return {"local/a": root / "a", "local/b": root / "b", "local/b_raw": root / "b_raw"}


def annotation_step(preprocessor) -> ConsensusAnnotationStep:
    return next(s for s in preprocessor.steps if isinstance(s, ConsensusAnnotationStep))


@pytest.fixture(scope="module")
def checkpoint(datasets, tmp_path_factory) -> Path:
    """A binary-mode policy and its preprocessors trained (built) on dataset a, saved as lerobot-train does."""
    from tests.policy_helpers import make_config

    out = tmp_path_factory.mktemp("ckpt")
    meta = LeRobotDatasetMetadata("local/a", root=datasets["local/a"])
    config = make_config(mode="binary")
    config.input_features = {}  # from the dataset, as make_policy does
    policy = make_policy(config, ds_meta=meta)
    preprocessor, postprocessor = make_pre_post_processors(config, dataset_stats=meta.stats)
    for part in (policy, preprocessor, postprocessor):
        part.save_pretrained(out)
    return out


def load_for_training(checkpoint: Path, repo_id: str, root: Path):
    """What lerobot-train does with `--policy.path=<checkpoint> --dataset.repo_id=... --dataset.root=...`."""
    config = PreTrainedConfig.from_pretrained(checkpoint)
    config.pretrained_path = checkpoint
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    make_policy(config, ds_meta=meta)
    preprocessor, _ = make_pre_post_processors(config, pretrained_path=str(checkpoint), dataset_stats=meta.stats)
    return annotation_step(preprocessor)


def test_the_saved_table_names_its_dataset(checkpoint, datasets):
    saved = annotation_step(PolicyProcessorPipeline.from_pretrained(checkpoint, "policy_preprocessor.json"))
    fresh = ConsensusAnnotationStep.from_dataset_root(datasets["local/a"])
    assert saved.dataset_repo_id == "local/a" and saved.dataset_fingerprint == fresh.dataset_fingerprint
    assert (
        fresh.dataset_fingerprint != ConsensusAnnotationStep.from_dataset_root(datasets["local/b"]).dataset_fingerprint
    )


def test_training_on_another_dataset_rebuilds_the_table_from_it(checkpoint, datasets, caplog):
    with caplog.at_level(logging.WARNING):
        step = load_for_training(checkpoint, "local/b", datasets["local/b"])
    expected = ConsensusAnnotationStep.from_dataset_root(datasets["local/b"])
    assert step.dataset_repo_id == "local/b" and step.dataset_fingerprint == expected.dataset_fingerprint
    assert "rebuilt it from the training dataset local/b" in caplog.text
    index = expected.table["index"][-3:]  # frames past dataset a's range: a KeyError before
    out = step({"complementary_data": {"index": index}, "action": torch.zeros(3, 2)})
    assert torch.equal(out["complementary_data"]["quality.score"], expected.table["quality.score"][-3:])


def test_resuming_on_the_same_dataset_keeps_the_table(checkpoint, datasets, caplog):
    with caplog.at_level(logging.WARNING):
        step = load_for_training(checkpoint, "local/a", datasets["local/a"])
    assert step.dataset_repo_id == "local/a" and "rebuilt" not in caplog.text


def test_training_on_a_dataset_without_labels_stops_with_the_reason(checkpoint, datasets):
    with pytest.raises(ValueError, match=r"read from local/a .*needs quality labels.*lerobot-contrastive-annotate"):
        load_for_training(checkpoint, "local/b_raw", datasets["local/b_raw"])


@pytest.fixture(scope="module")
def neighbour_data(tmp_path_factory) -> dict[str, Path]:
    """Two annotated datasets with bad-labelled frames (k = 1) whose frame indices overlap."""
    root = tmp_path_factory.mktemp("neighbours")
    for name, episodes, seed in (("a", 5, 2), ("b", 6, 3)):
        write_pusht_dataset(simulate_episodes(episodes, 30, seed=seed), f"local/{name}_raw", root / f"{name}_raw")
        annotate_dataset(f"local/{name}_raw", root / f"{name}_raw", f"local/{name}", root / name, k=1.0)
    return {"local/a": root / "a", "local/b": root / "b"}


def test_the_index_of_negatives_follows_the_training_dataset(neighbour_data, tmp_path, caplog):
    """negatives=neighbours: the nearest_bad_chunks index saved with a checkpoint of dataset a is rebuilt for b."""
    from tests.policy_helpers import make_config

    def negatives_step(preprocessor) -> NearestBadChunksStep:
        return next(s for s in preprocessor.steps if isinstance(s, NearestBadChunksStep))

    meta_a = LeRobotDatasetMetadata("local/a", root=neighbour_data["local/a"])
    config = make_config(mode="binary", contrastive={"negatives": "neighbours", "generator_negatives": 2})
    config.input_features = {}
    policy = make_policy(config, ds_meta=meta_a)
    preprocessor, postprocessor = make_pre_post_processors(config, dataset_stats=meta_a.stats)
    for part in (policy, preprocessor, postprocessor):
        part.save_pretrained(tmp_path)
    saved = negatives_step(preprocessor).table

    def load(repo_id: str):
        loaded = PreTrainedConfig.from_pretrained(tmp_path)
        loaded.pretrained_path = tmp_path
        meta = LeRobotDatasetMetadata(repo_id, root=neighbour_data[repo_id])
        make_policy(loaded, ds_meta=meta)
        pre, _ = make_pre_post_processors(loaded, pretrained_path=str(tmp_path), dataset_stats=meta.stats)
        return negatives_step(pre).table, loaded

    with caplog.at_level(logging.WARNING):
        same, _ = load("local/a")
    assert all(torch.equal(same[k], saved[k]) for k in saved) and "index of negatives" not in caplog.text
    with caplog.at_level(logging.WARNING):
        other, loaded = load("local/b")
    assert "index of negatives was built from another dataset" in caplog.text
    expected = make_negatives_step(loaded).table
    assert all(torch.equal(other[k], expected[k]) for k in expected)
    assert other["index"].numel() != saved["index"].numel()  # dataset b's frames, not a's
    # lerobot-eval (no policy loaded for training before the preprocessor) keeps the saved index.
    evaluated = negatives_step(PolicyProcessorPipeline.from_pretrained(tmp_path, "policy_preprocessor.json")).table
    assert all(torch.equal(evaluated[k], saved[k]) for k in saved)
