"""Same-state negatives of the generator's contrast: noised copies of a sample's own chunk, and the chunks of
bad-labelled demonstrations at the observations nearest to the sample's.

Noised own chunks are made on the fly with the paper's temporally correlated noise (annotation/noise.py:
Ornstein-Uhlenbeck or a held bias). Nearest bad chunks come from an index built once per training dataset
(`NearestBadChunksStep.from_dataset`, k-d trees over the normalised state of the frames, each input group scaled by
1 / sqrt(its dims) so that agent position and block keypoints weigh the same): the processor step saves it with the
preprocessor and adds each training sample's negatives to its batch as `negatives.action`.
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


def _nearest_bad_of_other_episodes(state: np.ndarray, episode: np.ndarray, bad: np.ndarray, k: int) -> np.ndarray:
    """Rows (F, k) of the k bad frames nearest to each frame's `state` (F, D) among the bad rows `bad` of the other
    episodes (`episode` (F,)), exactly (a k-d tree per episode that has bad frames), nearest first; with fewer than
    k such frames they repeat, and a frame without any (one of the only bad episode's) gets -1."""
    bad_episodes = np.unique(episode[bad])
    if bad_episodes.size == 0:
        raise ValueError("`contrastive.negatives=neighbours` needs bad-labelled frames, and the dataset has none.")
    nearest = np.full((len(state), k), -1, dtype=np.int64)
    groups = [(np.flatnonzero(~np.isin(episode, bad_episodes)), bad)]  # good episodes: every bad frame is another's
    groups += [(np.flatnonzero(episode == e), bad[episode[bad] != e]) for e in bad_episodes]
    for rows, candidates in groups:
        if rows.size and candidates.size:
            _, found = cKDTree(state[candidates]).query(state[rows], k=min(k, candidates.size))
            found = candidates[np.asarray(found).reshape(rows.size, -1)]
            nearest[rows] = found[:, np.arange(k) % found.shape[1]]
    return nearest


def _empty_index() -> dict[str, Tensor]:
    return {"index": torch.empty(0, dtype=torch.int64), "actions": torch.empty(0, 0),
            "episode_start": torch.empty(0, dtype=torch.int64), "episode_end": torch.empty(0, dtype=torch.int64),
            "nearest": torch.empty(0, 0, dtype=torch.int64)}  # fmt: skip


@ProcessorStepRegistry.register("nearest_bad_chunks")
@dataclass
class NearestBadChunksStep(ProcessorStep):
    """Adds `negatives.action`, (B, K, horizon, A) normalised: the chunks of the K bad frames of other episodes whose
    normalised `observation.state` / `observation.environment_state` are nearest to each sample's, in the distance
    sum over the groups of the mean squared difference per dim (Push-T: the agent's 2 dims count as much as the
    block's 16 keypoint dims). A frame is never its own negative, nor a frame of its own episode: when every bad
    frame is in one episode, that episode's frames get noised copies of their own chunk instead (the `noised`
    negatives, `noise` / `noise_std` as `contrastive.negative_noise` / `negative_noise_std`), which the build logs.

    `table` holds, per dataset row (F rows sorted by frame `index`): "index" (F,), "actions" (F, A) normalised,
    "episode_start" / "episode_end" (F,) the rows of the row's episode (inclusive), "nearest" (F, K) rows (-1: none,
    noised instead). A chunk of frame row j covers rows j - n_obs_steps + 1 ... + horizon, clamped to its episode
    (as LeRobot pads). A transition without `index` (inference) or an empty table passes unchanged. Runs after
    normalisation.
    """

    n_obs_steps: int = 2
    horizon: int = 16
    noise: str = "ou"
    noise_std: float = 0.08
    table: dict[str, Tensor] = field(default_factory=_empty_index)

    @classmethod
    def from_dataset(cls, root, config, normalize: NormalizerProcessorStep) -> "NearestBadChunksStep":
        """Builds the index of the dataset at `root` for `config` (K = `contrastive.generator_negatives`), with
        observations and actions normalised by the policy's `normalize` step. A frame is bad when the quality the
        policy reads (`config.quality_feature`) is below GOOD_THRESHOLD, as the contrast, its logs and the ambient
        baseline split samples (policy/contrast.py)."""
        keys = [k for k in (OBS_STATE, OBS_ENV_STATE) if k in config.input_features]
        if not keys:
            raise ValueError(
                "`contrastive.negatives=neighbours` finds the nearest observations by `observation.state` or "
                "`observation.environment_state`, and this dataset has neither: use `contrastive.negatives=noised`."
            )
        columns = read_columns(root, ["index", "episode_index", config.quality_feature, ACTION, *keys])
        order = np.argsort(np.asarray(columns["index"]).reshape(-1))
        column = {k: torch.as_tensor(np.stack(v)[order], dtype=torch.float32) for k, v in columns.items()}
        normalised = normalize(create_transition(observation={k: column[k] for k in keys}, action=column[ACTION]))
        # Each input group (agent position, block keypoints) weighs the same: its mean squared difference per dim.
        state = torch.cat([v / v.shape[1] ** 0.5 for v in (normalised[TransitionKey.OBSERVATION][k] for k in keys)],
                          dim=1).numpy()  # fmt: skip
        episode = column["episode_index"].reshape(-1).long()
        bad = torch.nonzero(column[config.quality_feature].reshape(-1) < GOOD_THRESHOLD).reshape(-1).numpy()
        k = config.contrastive.generator_negatives
        nearest = _nearest_bad_of_other_episodes(state, episode.numpy(), bad, k)
        if (episode[1:] < episode[:-1]).any():
            raise ValueError("episodes are not contiguous in frame `index` order")
        first = torch.searchsorted(episode, episode, right=False)
        last = torch.searchsorted(episode, episode, right=True) - 1
        table = {"index": column["index"].reshape(-1).long(), "actions": normalised[TransitionKey.ACTION],
                 "episode_start": first, "episode_end": last, "nearest": torch.as_tensor(nearest)}  # fmt: skip
        logging.info("nearest_bad_chunks: %d frames, %d bad-labelled, %d negatives each", len(state), bad.size, k)
        if (alone := nearest[:, 0] < 0).any():
            logging.warning("nearest_bad_chunks: all %d bad frames are in episode %d, so its %d frames have no bad frame "
                            "of another episode: their negatives are noised copies of their own chunk (%s, std %g).",
                            bad.size, episode[bad[0]].item(), alone.sum(), config.contrastive.negative_noise,
                            config.contrastive.negative_noise_std)  # fmt: skip
        return cls(n_obs_steps=config.n_obs_steps, horizon=config.horizon, noise=config.contrastive.negative_noise,
                   noise_std=config.contrastive.negative_noise_std, table=table)  # fmt: skip

    def __call__(self, transition: EnvTransition) -> EnvTransition:
        complementary = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        if "index" not in complementary or self.table["index"].numel() == 0:
            return transition
        rows = provenance.frame_rows(self.table["index"], complementary["index"], "nearest_bad_chunks",
                                     "the index of negatives")  # fmt: skip
        neighbours = self.table["nearest"][rows]  # (B, K), -1: none
        alone, neighbours = neighbours[:, 0] < 0, neighbours.clamp_min(0)
        offsets = torch.arange(self.horizon) - (self.n_obs_steps - 1)
        chunk_rows = neighbours.unsqueeze(-1) + offsets  # (B, K, H)
        low = self.table["episode_start"][neighbours].unsqueeze(-1)
        high = self.table["episode_end"][neighbours].unsqueeze(-1)
        chunk_rows = torch.maximum(torch.minimum(chunk_rows, high), low)
        action = transition.get(TransitionKey.ACTION)
        device = action.device if isinstance(action, Tensor) else "cpu"
        negatives = self.table["actions"][chunk_rows].to(device)
        if alone.any():  # the own chunk (B, H, A), noised, for the frames of the only bad episode
            alone = alone.to(device)
            negatives[alone] = noised_chunks(action[alone].to(negatives), negatives.shape[1], self.noise, self.noise_std)
        complementary = dict(complementary)
        complementary[NEGATIVES_KEY] = negatives
        transition = dict(transition)
        transition[TransitionKey.COMPLEMENTARY_DATA] = complementary
        return transition

    def get_config(self) -> dict[str, Any]:
        return {
            "n_obs_steps": self.n_obs_steps,
            "horizon": self.horizon,
            "noise": self.noise,
            "noise_std": self.noise_std,
        }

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
