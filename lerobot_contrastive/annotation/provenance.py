"""Tables of a dataset's frames: looked up by frame index, tied to the dataset they were read from, and rebuilt from
the training dataset when a checkpoint's preprocessor is loaded for training on another.

Three preprocessor steps hold such a table, saved with the preprocessor: `consensus_annotation` (quality by frame,
annotation/processor_step.py), `nearest_bad_chunks` (same-state negatives, policy/negatives.py) and
`good_frame_batches` (the good frames drawn into training batches, policy/good_frames.py). Frame indices
restart at 0 in every dataset, so a table is only valid for the dataset it was built from: each carries the
fingerprint of its tensors (`table_fingerprint`).

The handoff. `lerobot-train --policy.path=<model>` (and `--resume`) loads the policy first, with the training
dataset (LeRobot's `make_policy` passes it to `from_pretrained`), then the saved preprocessor, in a second call that
receives nothing from the first. So the policy's `from_pretrained` hands the steps a builder per step (by registry
name) that makes that step from the training dataset (`hand_over_training_dataset`), in a context variable of the
loading thread; each step, once its saved table is loaded, takes its builder (`take_training_dataset`, once) and
replaces a table built from another dataset (`rebuilt_for_training`). Loading a preprocessor with no policy loaded
for training before it (lerobot-eval) takes nothing and keeps the saved tables, which inference does not read.
"""

import contextvars
import hashlib
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
import torch

Builder = Callable[[], Any]
"""Makes a processor step (with a `.table`) from the training dataset."""

_TRAINING_DATASET: contextvars.ContextVar[Mapping[str, Builder]] = contextvars.ContextVar(
    "training_dataset_builders", default=MappingProxyType({})
)


def table_fingerprint(table: dict[str, torch.Tensor]) -> str | None:
    """sha256 (16 hex digits) of a table's tensors (frame indices and what they map to); None for an empty table."""
    if table["index"].numel() == 0:
        return None
    digest = hashlib.sha256()
    for key in sorted(table):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(table[key].numpy()).tobytes())
    return digest.hexdigest()[:16]


def frame_rows(index: torch.Tensor, query: torch.Tensor, step: str, table: str) -> torch.Tensor:
    """The rows of frames `query` (any shape, int) in a table whose frame `index` (F,) is sorted, as (Q,) int64 on
    the CPU; a KeyError naming the `step` and its `table` when a frame is not in it (a table of another dataset)."""
    query = torch.as_tensor(query).detach().reshape(-1).to("cpu", torch.int64)
    rows = torch.searchsorted(index, query).clamp(max=index.numel() - 1)
    unknown = index[rows] != query
    if unknown.any():
        raise KeyError(
            f"{step}: frame index {query[unknown][:5].tolist()} not in {table} ({index.numel()} frames, index "
            f"{int(index[0])}..{int(index[-1])}); was the preprocessor built from a different dataset?"
        )
    return rows


def hand_over_training_dataset(builders: Mapping[str, Builder]) -> None:
    """Called when a policy is loaded for training: `builders[name]()` makes the training dataset's step `name`
    (a processor registry name) for the preprocessor loaded next; replaces any earlier handoff of this context."""
    _TRAINING_DATASET.set(dict(builders))


def take_training_dataset(name: str) -> Builder | None:
    """The builder handed over for step `name` (once), or None when no policy was loaded for training since."""
    builders = _TRAINING_DATASET.get()
    if name not in builders:
        return None
    _TRAINING_DATASET.set({k: v for k, v in builders.items() if k != name})
    return builders[name]


def rebuilt_for_training(name: str, fingerprint: str | None, saved_from: str | None = None) -> Any | None:
    """The training dataset's step `name` when a policy loaded for training handed one over and its table differs
    from the saved one (of `fingerprint`); None otherwise (keep the saved table). `saved_from` (where the saved
    table came from, a sentence) is put before the message of a ValueError of the builder."""
    if (build := take_training_dataset(name)) is None:
        return None
    try:
        fresh = build()
    except ValueError as err:
        if saved_from is None:
            raise
        raise ValueError(f"{saved_from}; {err}") from err
    return None if table_fingerprint(fresh.table) == fingerprint else fresh
