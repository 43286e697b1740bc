"""Good-frame batches: every training batch holds at least a set share of good-labelled frames.

With few good demonstrations among many bad ones, LeRobot's sampler (uniform over frames; lerobot-train 0.6.1
takes no other sampler) gives each batch about the good share of the dataset: 10 good demos of 206 put ~3 good
frames in a batch of 64, so the good-conditioned generator (and every imitation term of the good samples) learns
from a twentieth of the batches good-only filtering trains on. `contrastive.good_batch_fraction` = f replaces, in
each training batch of B rows with fewer than ceil(f B) good rows, randomly chosen bad rows by good frames drawn
uniformly from the dataset's good-labelled frames, read through `LeRobotDataset` with the policy's delta timestamps
(so a drawn row is exactly what LeRobot's loader gives for that frame: observation history, action chunk, padding
masks, task). The dataset's image transforms (`--dataset.image_transforms`) are not applied to drawn rows, and they
are drawn from every good-labelled frame of the dataset, whatever `--dataset.episodes` selects.
With `contrastive.good_batch_adds_good_share` the least share grows with the dataset's good-labelled share p
(`batch_good_share`): f + p, so the bad rows keep about 1 - f of a batch when good demos are scarce and few rows
when they are plentiful, where good-only filtering is the recipe to beat.

The processor step runs first in the preprocessor (before renaming), so a drawn row goes through every later step
(labels looked up by its frame index, normalisation, negatives) as a loaded one does. A transition without `index`
(inference) passes unchanged.
"""

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.lerobot_types import EnvTransition, TransitionKey
from lerobot.processor.converters import batch_to_transition
from lerobot.processor.pipeline import ProcessorStep, ProcessorStepRegistry
from torch import Tensor
from torch.utils.data import default_collate

from lerobot_contrastive.annotation import provenance
from lerobot_contrastive.annotation.labels import GOOD_THRESHOLD
from lerobot_contrastive.data.parquet_columns import read_columns

STEP_NAME = "good_frame_batches"
# The largest least good share `contrastive.good_batch_adds_good_share` gives a batch: a few bad rows stay.
MAX_ADDED_SHARE = 0.95


def batch_good_share(fraction: float, good_frames: int, frames: int, adds_good_share: bool) -> float:
    """The least share, in [0, 1), of good rows in a training batch: `fraction`, or with `adds_good_share`
    min(fraction + good_frames / frames, MAX_ADDED_SHARE) (frames: the dataset's, good_frames: its good-labelled)."""
    return min(fraction + good_frames / frames, MAX_ADDED_SHARE) if adds_good_share else fraction


def good_frame_indices(root, quality_feature: str) -> Tensor:
    """Sorted frame `index` values (F_good,) of the dataset at `root` whose `quality_feature` is >= GOOD_THRESHOLD."""
    columns = read_columns(root, ["index", quality_feature])
    if quality_feature not in columns:
        raise ValueError(
            f"`contrastive.good_batch_fraction` needs the `{quality_feature}` column in the dataset at {root}: "
            "annotate it first with `lerobot-contrastive-annotate`."
        )
    quality = torch.tensor(columns[quality_feature]).reshape(-1)
    index = torch.tensor(columns["index"]).reshape(-1).long()
    return torch.sort(index[quality >= GOOD_THRESHOLD]).values


def _splice(loaded: Any, drawn: Any, rows: Tensor, batch_size: int) -> Any:
    """`loaded` (a batch's tensor (B, ...) or list of B items) with `rows` replaced by `drawn`'s (len(rows), ...);
    a value that is not per-row (first dimension other than B) passes unchanged."""
    if isinstance(loaded, Tensor) and loaded.ndim > 0 and loaded.shape[0] == batch_size:
        drawn = torch.as_tensor(drawn)
        if tuple(loaded.shape[1:]) != tuple(drawn.shape[1:]):
            raise ValueError(f"{STEP_NAME}: a loaded row of shape {tuple(loaded.shape[1:])} cannot take a drawn good "
                             f"frame of shape {tuple(drawn.shape[1:])}: the batch was not loaded with the policy's "
                             "delta timestamps (pass a training batch, or drop its 'index' to skip this step)")  # fmt: skip
        out = loaded.clone()
        out[rows.to(loaded.device)] = drawn.to(loaded)
        return out
    if isinstance(loaded, list | tuple) and len(loaded) == batch_size:
        out = list(loaded)
        for row, value in zip(rows.tolist(), drawn, strict=True):
            out[row] = value
        return type(loaded)(out)
    return loaded


@ProcessorStepRegistry.register(STEP_NAME)
@dataclass
class GoodFrameBatchesStep(ProcessorStep):
    """Raises the good rows of a training batch to ceil(`fraction` B) (see the module docstring).

    `good_index` (F_good,) holds the frame `index` values of the good-labelled frames (saved with the preprocessor,
    rebuilt from the training dataset on `--resume` when its labels changed); `repo_id` / `root` / `delta_timestamps`
    say where and how to read them (the dataset is opened at the first training batch).
    """

    fraction: float = 0.0
    repo_id: str | None = None
    root: str | None = None
    delta_timestamps: dict[str, list[float]] | None = None
    good_index: Tensor = field(default_factory=lambda: torch.empty(0, dtype=torch.int64))

    def __post_init__(self) -> None:
        self._dataset = None

    @classmethod
    def from_dataset(cls, meta, config) -> "GoodFrameBatchesStep":
        """The step of `config.contrastive.good_batch_fraction` for the dataset of `meta` (LeRobot's
        LeRobotDatasetMetadata); an error when that dataset has no good-labelled frame."""
        good = good_frame_indices(meta.root, config.quality_feature)
        if good.numel() == 0:
            raise ValueError(
                f"`contrastive.good_batch_fraction={config.contrastive.good_batch_fraction}` draws good-labelled "
                f"frames, and the dataset at {meta.root} has none ({config.quality_feature} < {GOOD_THRESHOLD} "
                "everywhere)."
            )
        c = config.contrastive
        fraction = batch_good_share(c.good_batch_fraction, good.numel(), meta.total_frames,
                                    c.good_batch_adds_good_share)  # fmt: skip
        logging.info("%s: %d good-labelled frames of %d; at least %.0f %% of each training batch", STEP_NAME,
                     good.numel(), meta.total_frames, 100 * fraction)  # fmt: skip
        return cls(fraction=fraction, repo_id=meta.repo_id, root=str(meta.root),
                   delta_timestamps=resolve_delta_timestamps(config, meta), good_index=good)  # fmt: skip

    def dataset(self):
        """The training dataset, opened once (LeRobotDataset with the policy's delta timestamps)."""
        if self._dataset is None:
            from lerobot.datasets import LeRobotDataset

            if self.root is None:
                raise ValueError(f"{STEP_NAME}: no training dataset recorded, cannot draw good frames")
            self._dataset = LeRobotDataset(self.repo_id, root=self.root, delta_timestamps=self.delta_timestamps)
        return self._dataset

    def draw(self, indices: Tensor) -> EnvTransition:
        """The rows of frames `indices` (n,) as LeRobot's loader gives them, collated, as a transition."""
        dataset = self.dataset()
        lookup = getattr(dataset, "absolute_to_relative_idx", None)
        items = [dataset[lookup[i] if lookup else i] for i in indices.tolist()]
        got = torch.as_tensor([int(item["index"]) for item in items])
        if not torch.equal(got, indices):
            raise ValueError(f"{STEP_NAME}: the dataset at {self.root} does not hold frames {indices.tolist()} at "
                             "their positions: it is not the dataset the good frames were read from")  # fmt: skip
        return batch_to_transition(default_collate(items))

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        complementary = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        if "index" not in complementary or self.fraction <= 0 or self.good_index.numel() == 0:
            return transition
        index = torch.as_tensor(complementary["index"]).reshape(-1).cpu()
        bad_rows = torch.nonzero(~torch.isin(index, self.good_index)).reshape(-1)
        missing = min(math.ceil(self.fraction * index.numel()) - (index.numel() - bad_rows.numel()), bad_rows.numel())
        if missing <= 0:
            return transition
        rows = bad_rows[torch.randperm(bad_rows.numel())[:missing]]
        drawn = self.draw(self.good_index[torch.randint(self.good_index.numel(), (missing,))])
        out, size = dict(transition), index.numel()
        for key in (TransitionKey.OBSERVATION, TransitionKey.COMPLEMENTARY_DATA):
            loaded, new = transition.get(key) or {}, drawn.get(key) or {}
            out[key] = {k: _splice(v, new[k], rows, size) if k in new else v for k, v in loaded.items()}
        out[TransitionKey.ACTION] = _splice(transition[TransitionKey.ACTION], drawn[TransitionKey.ACTION], rows, size)
        return out

    def get_config(self) -> dict[str, Any]:
        return {"fraction": self.fraction, "repo_id": self.repo_id, "root": self.root,
                "delta_timestamps": self.delta_timestamps}  # fmt: skip

    @property
    def table(self) -> dict[str, Tensor]:
        """The frame table (provenance.py): "index", the good frames."""
        return {"index": self.good_index}

    def state_dict(self) -> dict[str, Tensor]:
        return {"index": self.good_index.clone()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        """Loads the saved good frames; a policy loaded for training takes the training dataset's when they differ."""
        self.good_index = torch.as_tensor(state["index"]).long()
        fresh = provenance.rebuilt_for_training(STEP_NAME, provenance.table_fingerprint(self.table))
        if fresh is not None:
            logging.warning("%s: the checkpoint's good frames were read from %s; now drawn from the training dataset "
                            "%s (%d good frames).", STEP_NAME, self.root, fresh.root, fresh.good_index.numel())  # fmt: skip
            self.__dict__.update(fresh.__dict__)

    def transform_features(self, features):
        # Replaces rows of a batch; its features are unchanged.
        return features
