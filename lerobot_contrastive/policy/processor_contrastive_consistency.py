"""Pre/post-processors of the ``contrastive_consistency`` policy.

Input:  (good_frame_batches: good rows drawn in, `contrastive.good_batch_fraction` > 0) -> rename -> add batch dim
        -> consensus_annotation (quality by frame index) -> device -> normalise
        (-> nearest_bad_chunks, the same-state negatives of `contrastive.negatives=neighbours`).
Output: unnormalise -> cpu. The annotation step reads the `quality.*` columns of the training dataset,
which LeRobot's `make_policy` records on the config as `_runtime_dataset_meta` before the processors are
made; it is saved with the preprocessor, so `--resume` and evaluation need no dataset.
"""

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines

from lerobot_contrastive.annotation import label_checks
from lerobot_contrastive.annotation.processor_step import ConsensusAnnotationStep
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.good_frames import STEP_NAME as GOOD_FRAMES, GoodFrameBatchesStep
from lerobot_contrastive.policy.negatives import NearestBadChunksStep


def make_annotation_step(config: ContrastiveConsistencyConfig) -> ConsensusAnnotationStep:
    """The quality table of the training dataset; an error before training when a mode needs labels and they are
    absent or all of one class, or when the dataset's annotation record (`meta/quality/`) names other episodes
    (annotation/label_checks.py)."""
    meta = getattr(config, "_runtime_dataset_meta", None)
    if meta is not None:
        label_checks.check_quality_record(meta.root)
    if not config.uses_labels:  # labels would be ignored: don't read them or store them in the preprocessor
        return ConsensusAnnotationStep()
    step = ConsensusAnnotationStep.from_dataset_root(meta.root) if meta is not None else ConsensusAnnotationStep()
    step.dataset_repo_id = getattr(meta, "repo_id", None)
    if not step.has_labels():
        where = f"dataset at {meta.root}" if meta is not None else "the dataset (none was given)"
        raise ValueError(
            f"`contrastive.mode={config.contrastive.mode}` needs quality labels, but {where} has no `quality.*` "
            "columns: annotate it with `lerobot-contrastive-annotate --repo_id=... --root=... --new_repo_id=... "
            "--new_root=...` and train on the new dataset."
        )
    label_checks.check_both_classes(meta.root, config.quality_feature, config.contrastive.mode)
    return step


def make_negatives_step(config: ContrastiveConsistencyConfig, normalize=None) -> NearestBadChunksStep:
    """The index of same-state negatives of the training dataset (`config._runtime_dataset_meta`), normalised by
    `normalize` (default: LeRobot's normaliser with that dataset's stats, as lerobot-train builds it)."""
    meta = config._runtime_dataset_meta
    normalize = normalize or make_default_policy_processor_steps(config, meta.stats).normalize
    return NearestBadChunksStep.from_dataset(meta.root, config, normalize)


def dataset_bound_steps(config: ContrastiveConsistencyConfig) -> dict[str, Any]:
    """Registry name -> builder of each preprocessor step of `config` whose table belongs to the training dataset
    (what a checkpoint loaded for training rebuilds, annotation/provenance.py)."""
    builders = {"consensus_annotation": lambda: make_annotation_step(config)}
    if config.contrastive.negatives == "neighbours":
        builders["nearest_bad_chunks"] = lambda: make_negatives_step(config)
    if config.contrastive.good_batch_fraction > 0:
        builders[GOOD_FRAMES] = lambda: GoodFrameBatchesStep.from_dataset(config._runtime_dataset_meta, config)
    return builders


def make_contrastive_consistency_pre_post_processors(
    config: ContrastiveConsistencyConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Builds the policy's (preprocessor, postprocessor) pair, LeRobot's default steps plus quality labels."""
    steps = make_default_policy_processor_steps(config, dataset_stats)
    input_steps = [steps.rename_observations, steps.add_batch_dim, make_annotation_step(config), steps.to_device,
                   steps.normalize]  # fmt: skip
    if config.contrastive.good_batch_fraction > 0:
        # make_annotation_step has checked that the training dataset is given and labelled; drawn rows go through
        # every later step as loaded ones do.
        input_steps.insert(0, GoodFrameBatchesStep.from_dataset(config._runtime_dataset_meta, config))
    if config.contrastive.negatives == "neighbours":
        # make_annotation_step has checked that the training dataset is given and labelled.
        input_steps.append(make_negatives_step(config, steps.normalize))
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=[steps.unnormalize, steps.to_cpu])
