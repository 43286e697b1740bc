"""Which dataset a quality table belongs to, and which dataset this process trains on.

A saved `consensus_annotation` step carries the fingerprint of its table. `lerobot-train --policy.path=<model>`
(and `--resume`) loads the policy first, with the training dataset (LeRobot's `make_policy` passes it to
`from_pretrained`), then the saved preprocessor. LeRobot offers no hook between the two, so the policy
announces here how to build the training dataset's table, and the step, once loaded, takes that builder
and replaces a table from another dataset (`ConsensusAnnotationStep.load_state_dict`). The announcement is
taken once; loading a preprocessor with no policy loaded for training before it (lerobot-eval) keeps the
saved table, which inference does not read.
"""

import hashlib
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

_pending_builder: Callable[[], Any] | None = None


def table_fingerprint(table: dict[str, torch.Tensor]) -> str | None:
    """sha256 (16 hex digits) of the frame indices and quality values; None for an empty table."""
    if table["index"].numel() == 0:
        return None
    digest = hashlib.sha256()
    for key in sorted(table):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(table[key].numpy()).tobytes())
    return digest.hexdigest()[:16]


def announce_training_dataset(build_table: Callable[[], Any]) -> None:
    """Called when a policy is loaded for training: `build_table()` makes the training dataset's step."""
    global _pending_builder
    _pending_builder = build_table


def take_training_dataset() -> Callable[[], Any] | None:
    """The announced builder (once), or None when no policy was loaded for training since the last take."""
    global _pending_builder
    builder, _pending_builder = _pending_builder, None
    return builder
