"""``consensus_annotation`` processor step: per-frame demonstration quality looked up by frame ``index``.

LeRobot's ``batch_to_transition`` drops per-frame ``quality.*`` columns but keeps ``index`` in the
complementary data, and ``transition_to_batch`` returns every complementary key to the batch. This step
therefore holds the dataset's quality table (``index`` -> label, normalised score, strength) as tensors,
re-attaches the three values to each training batch, and is saved with the preprocessor (safetensors),
so the table survives ``--resume``. LeRobot's RA-BC weighting looks per-frame annotations up by
``index`` in the same way.

Frame indices restart at 0 in every dataset, so a table is only valid for the dataset it was read from: its
repo id and fingerprint are saved in the step's config, and when ``lerobot-train`` loads the step from a
checkpoint for a training run (``--policy.path``, ``--resume``) it is rebuilt from the training dataset if
that dataset's labels differ (see provenance.py), or training stops with the reason.
"""

import logging

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import torch
from lerobot.configs import PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import EnvTransition, TransitionKey
from lerobot.processor.pipeline import ProcessorStep, ProcessorStepRegistry

from lerobot_contrastive.annotation import provenance
from lerobot_contrastive.data.parquet_columns import data_files, read_columns

QUALITY_KEYS = ("quality.label", "quality.score", "quality.strength")


def _empty_table() -> dict[str, torch.Tensor]:
    return {"index": torch.empty(0, dtype=torch.int64)} | {k: torch.empty(0) for k in QUALITY_KEYS}


@ProcessorStepRegistry.register("consensus_annotation")
@dataclass
class ConsensusAnnotationStep(ProcessorStep):
    """Adds ``quality.label`` / ``quality.score`` / ``quality.strength`` (float32, shape (B,)) to a batch.

    ``table`` maps ``"index"`` (int64, (F,), sorted, unique global frame indices) and each quality key
    (float32, (F,)) to tensors. An empty table (dataset without annotations) makes the step a no-op, as
    does a transition without ``index`` (inference). ``dataset_repo_id`` names the dataset the table was read
    from; ``dataset_fingerprint`` is set from the table (``provenance.table_fingerprint``, None when empty).
    """

    table: dict[str, torch.Tensor] = field(default_factory=_empty_table)
    dataset_repo_id: str | None = None
    dataset_fingerprint: str | None = None

    def __post_init__(self) -> None:
        self._set_table(self.table)

    @classmethod
    def from_dataset_root(cls, root: Path | str) -> "ConsensusAnnotationStep":
        """Reads ``index`` and the ``quality.*`` columns of ``root/data/*/*.parquet``; absent -> empty table."""
        names = ["index", *QUALITY_KEYS]
        files = data_files(root)
        if not files or not set(names) <= set(pq.read_schema(files[0]).names):
            return cls()
        columns = read_columns(root, names)
        table = {k: torch.as_tensor(np.array(v).reshape(len(v), -1)[:, 0]) for k, v in columns.items()}
        return cls(table=table)

    def has_labels(self) -> bool:
        """True when the table holds at least one annotated frame."""
        return self._index.numel() > 0

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        complementary = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        if "index" not in complementary or not self.has_labels():
            return transition
        index = torch.as_tensor(complementary["index"])
        action = transition.get(TransitionKey.ACTION)
        device = action.device if isinstance(action, torch.Tensor) else index.device
        pos = provenance.frame_rows(self._index, index, "consensus_annotation", "the quality table")
        complementary = dict(complementary)
        for key in QUALITY_KEYS:
            complementary[key] = self._values[key][pos].to(device=device, dtype=torch.float32)
        transition = dict(transition)
        transition[TransitionKey.COMPLEMENTARY_DATA] = complementary
        return transition

    def get_config(self) -> dict[str, Any]:
        # The table is state (safetensors); which dataset it came from is config (JSON).
        return {"dataset_repo_id": self.dataset_repo_id, "dataset_fingerprint": self.dataset_fingerprint}

    def state_dict(self) -> dict[str, torch.Tensor]:
        # Saved even when empty, so that loading it always runs `load_state_dict` (the dataset check).
        return {"index": self._index.clone()} | {k: v.clone() for k, v in self._values.items()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Loads a saved table; when a policy was just loaded for training, follows the training dataset: its table
        replaces the saved one when the labels differ (provenance.py)."""
        self._set_table(state)
        source = f"{self.dataset_repo_id} (fingerprint {self.dataset_fingerprint})"
        fresh = provenance.rebuilt_for_training(
            "consensus_annotation", self.dataset_fingerprint, f"The checkpoint's quality table was read from {source}"
        )
        if fresh is None:
            return
        logging.warning(
            "consensus_annotation: the checkpoint's quality table was read from %s; rebuilt it from the training "
            "dataset %s (fingerprint %s, %d frames).", source, fresh.dataset_repo_id, fresh.dataset_fingerprint,
            fresh._index.numel(),
        )  # fmt: skip
        self._set_table(fresh.table)
        self.dataset_repo_id = fresh.dataset_repo_id

    def _set_table(self, state: dict[str, torch.Tensor]) -> None:
        state = state or _empty_table()
        missing = [k for k in ("index", *QUALITY_KEYS) if k not in state]
        if missing:
            raise KeyError(f"consensus_annotation state lacks {missing}")
        index = torch.as_tensor(state["index"]).to("cpu", torch.int64).reshape(-1)
        order = torch.argsort(index)
        index = index[order]
        if index.numel() > 1 and bool((index[1:] == index[:-1]).any()):
            raise ValueError("consensus_annotation: duplicate frame indices in the quality table")
        self._index = index
        self._values = {k: torch.as_tensor(state[k]).to("cpu", torch.float32).reshape(-1)[order] for k in QUALITY_KEYS}
        self.table = {"index": self._index} | self._values
        self.dataset_fingerprint = provenance.table_fingerprint(self.table)

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        # Adds complementary data only; observation and action features are unchanged.
        return features
