"""Same-state negatives of the generator's contrast: noised copies of a sample's own chunk, and the chunks of
bad-labelled demonstrations at the observations nearest to the sample's.

Noised own chunks are made on the fly with the paper's temporally correlated noise (annotation/noise.py:
Ornstein-Uhlenbeck or a held bias). Nearest bad chunks come from an index built once per training dataset
(`NearestBadChunksStep.from_dataset`, a k-d tree over the normalised state of every frame): the processor step
saves it with the preprocessor and adds each training sample's negatives to its batch as `negatives.action`.
"""

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from lerobot.lerobot_types import EnvTransition, TransitionKey
from lerobot.processor import NormalizerProcessorStep
from lerobot.processor.converters import create_transition
from lerobot.processor.pipeline import ProcessorStep, ProcessorStepRegistry
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from scipy.spatial import cKDTree
from torch import Tensor

from lerobot_contrastive.annotation import provenance
from lerobot_contrastive.annotation.labels import GOOD_THRESHOLD
from lerobot_contrastive.annotation.noise import held_bias_noise, ou_noise
from lerobot_contrastive.data.parquet_columns import read_columns

NEGATIVES_KEY = "negatives.action"
# annotation/noise.py's defaults (the paper's noise): OU mean reversion per step, and the steps a bias is held.
OU_THETA = 0.15
BIAS_DURATION = 10
# Nearest bad frames queried per frame before those of the frame's own episode are dropped.
_EXTRA_NEIGHBOURS = 64


def noised_chunks(chunks: Tensor, count: int, kind: str, std: float) -> Tensor:
    """`count` noised copies of each chunk: (B, H, A) -> (B, count, H, A), clipped to the normalised range [-1, 1].

    kind "ou": Ornstein-Uhlenbeck noise of stationary std `std` (normalised action units), started in its
    stationary regime (a burn-in of 3 / theta steps is dropped); kind "bias": a random offset of length `std`
    per 2-D action pair, held `BIAS_DURATION` steps, at a random phase. Seeded from torch's generator.
    """
    b, h, a = chunks.shape
    rng = np.random.default_rng(int(torch.randint(2**62, ()).item()))
    burn = int(np.ceil(3 / OU_THETA))

    def draw() -> np.ndarray:  # (h, 2)
        if kind == "ou":
            return ou_noise(h + burn, rng, std, OU_THETA)[burn:]
        start = int(rng.integers(BIAS_DURATION))
        return held_bias_noise(h + BIAS_DURATION, rng, std, BIAS_DURATION)[start : start + h]

    pairs = -(-a // 2)
    noise = np.stack([np.concatenate([draw() for _ in range(pairs)], axis=1)[:, :a] for _ in range(b * count)])
    noise = torch.as_tensor(noise, dtype=chunks.dtype, device=chunks.device).reshape(b, count, h, a)
    return (chunks.unsqueeze(1) + noise).clamp(-1, 1)


def _empty_index() -> dict[str, Tensor]:
    return {"index": torch.empty(0, dtype=torch.int64), "actions": torch.empty(0, 0),
            "episode_start": torch.empty(0, dtype=torch.int64), "episode_end": torch.empty(0, dtype=torch.int64),
            "nearest": torch.empty(0, 0, dtype=torch.int64)}  # fmt: skip


@ProcessorStepRegistry.register("nearest_bad_chunks")
@dataclass
class NearestBadChunksStep(ProcessorStep):
    """Adds `negatives.action`, (B, K, horizon, A) normalised: the chunks of the K bad-labelled frames (of other
    episodes) whose normalised `observation.state` / `observation.environment_state` are nearest to each sample's.

    `table` holds, per dataset row (F rows sorted by frame `index`): "index" (F,), "actions" (F, A) normalised,
    "episode_start" / "episode_end" (F,) the rows of the row's episode (inclusive), "nearest" (F, K) rows. A chunk
    of frame row j covers rows j - n_obs_steps + 1 ... + horizon, clamped to its episode (as LeRobot pads).
    A transition without `index` (inference) or an empty table passes unchanged. Runs after normalisation.
    """

    n_obs_steps: int = 2
    horizon: int = 16
    table: dict[str, Tensor] = field(default_factory=_empty_index)

    @classmethod
    def from_dataset(cls, root, config, normalize: NormalizerProcessorStep) -> "NearestBadChunksStep":
        """Builds the index of the dataset at `root` for `config` (K = `contrastive.generator_negatives`), with
        observations and actions normalised by the policy's `normalize` step."""
        keys = [k for k in (OBS_STATE, OBS_ENV_STATE) if k in config.input_features]
        if not keys:
            raise ValueError(
                "`contrastive.negatives=neighbours` finds the nearest observations by `observation.state` or "
                "`observation.environment_state`, and this dataset has neither: use `contrastive.negatives=noised`."
            )
        columns = read_columns(root, ["index", "episode_index", "quality.label", ACTION, *keys])
        order = np.argsort(np.asarray(columns["index"]).reshape(-1))
        column = {k: torch.as_tensor(np.stack(v)[order], dtype=torch.float32) for k, v in columns.items()}
        normalised = normalize(create_transition(observation={k: column[k] for k in keys}, action=column[ACTION]))
        state = torch.cat([normalised[TransitionKey.OBSERVATION][k] for k in keys], dim=1).numpy()
        episode = column["episode_index"].reshape(-1).long()
        bad = torch.nonzero(column["quality.label"].reshape(-1) < GOOD_THRESHOLD).reshape(-1).numpy()
        if bad.size == 0:
            raise ValueError("`contrastive.negatives=neighbours` needs bad-labelled frames, and the dataset has none.")
        k = config.contrastive.generator_negatives
        _, found = cKDTree(state[bad]).query(state, k=min(bad.size, k + _EXTRA_NEIGHBOURS))
        found = bad[np.asarray(found).reshape(len(state), -1)]
        nearest = np.empty((len(state), k), dtype=np.int64)
        for row, rows in enumerate(found):
            other = rows[episode.numpy()[rows] != episode[row].item()]
            picked = other if other.size else rows  # a frame of the only bad episode: its own episode's frames
            nearest[row] = picked[np.arange(k) % picked.size][:k]
        if (episode[1:] < episode[:-1]).any():
            raise ValueError("episodes are not contiguous in frame `index` order")
        first = torch.searchsorted(episode, episode, right=False)
        last = torch.searchsorted(episode, episode, right=True) - 1
        table = {"index": column["index"].reshape(-1).long(), "actions": normalised[TransitionKey.ACTION],
                 "episode_start": first, "episode_end": last, "nearest": torch.as_tensor(nearest)}  # fmt: skip
        logging.info("nearest_bad_chunks: %d frames, %d bad-labelled, %d negatives each", len(state), bad.size, k)
        return cls(n_obs_steps=config.n_obs_steps, horizon=config.horizon, table=table)

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        complementary = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        if "index" not in complementary or self.table["index"].numel() == 0:
            return transition
        rows = provenance.frame_rows(self.table["index"], complementary["index"], "nearest_bad_chunks",
                                     "the index of negatives")  # fmt: skip
        neighbours = self.table["nearest"][rows]  # (B, K)
        offsets = torch.arange(self.horizon) - (self.n_obs_steps - 1)
        chunk_rows = neighbours.unsqueeze(-1) + offsets  # (B, K, H)
        low = self.table["episode_start"][neighbours].unsqueeze(-1)
        high = self.table["episode_end"][neighbours].unsqueeze(-1)
        chunk_rows = torch.maximum(torch.minimum(chunk_rows, high), low)
        action = transition.get(TransitionKey.ACTION)
        device = action.device if isinstance(action, Tensor) else "cpu"
        complementary = dict(complementary)
        complementary[NEGATIVES_KEY] = self.table["actions"][chunk_rows].to(device)
        transition = dict(transition)
        transition[TransitionKey.COMPLEMENTARY_DATA] = complementary
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"n_obs_steps": self.n_obs_steps, "horizon": self.horizon}

    def state_dict(self) -> dict[str, Tensor]:
        return {k: v.clone() for k, v in self.table.items()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        """Loads a saved index; when a policy was just loaded for training, rebuilds it from the training dataset
        if that gives another (frame indices restart at 0 in every dataset: a stale index would pass the lookup
        and hand out another dataset's chunks)."""
        self.table = {k: torch.as_tensor(state[k]) for k in _empty_index()}
        fresh = provenance.rebuilt_for_training("nearest_bad_chunks", provenance.table_fingerprint(self.table))
        if fresh is not None:
            logging.warning("nearest_bad_chunks: the checkpoint's index of negatives was built from another dataset "
                            "(or other labels); rebuilt it from the training dataset (%d frames).",
                            fresh.table["index"].numel())  # fmt: skip
            self.table = fresh.table

    def transform_features(self, features):
        # Adds complementary data only; observation and action features are unchanged.
        return features
