"""Which dataset a quality table belongs to, and which dataset this process trains on.

A saved `consensus_annotation` step carries the fingerprint of its table, a saved `nearest_bad_chunks` step
that of its index. `lerobot-train --policy.path=<model>` (and `--resume`) loads the policy first, with the
training dataset (LeRobot's `make_policy` passes it to `from_pretrained`), then the saved preprocessor. LeRobot
offers no hook between the two, so the policy announces here how to build each dataset-bound step from the
training dataset, and each step, once loaded, takes its builder (by registry name) and replaces a table built
from another dataset (`load_state_dict`). Each builder is taken once; loading a preprocessor with no policy
loaded for training before it (lerobot-eval) keeps the saved tables, which inference does not read.
"""

import hashlib
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

_pending_builders: dict[str, Callable[[], Any]] = {}


def table_fingerprint(table: dict[str, torch.Tensor]) -> str | None:
    """sha256 (16 hex digits) of a table's tensors (frame indices and what they map to); None for an empty table."""
    if table["index"].numel() == 0:
        return None
    digest = hashlib.sha256()
    for key in sorted(table):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(table[key].numpy()).tobytes())
    return digest.hexdigest()[:16]


def announce_training_dataset(builders: dict[str, Callable[[], Any]]) -> None:
    """Called when a policy is loaded for training: `builders[name]()` makes the training dataset's step `name`
    (a processor registry name); replaces any earlier announcement."""
    global _pending_builders
    _pending_builders = dict(builders)


def take_training_dataset(name: str) -> Callable[[], Any] | None:
    """The builder announced for step `name` (once), or None when no policy was loaded for training since."""
    return _pending_builders.pop(name, None)
