"""Consensus annotation of a Push-T LeRobotDataset into a NEW dataset with per-frame ``quality.*`` features.

Every frame gets float32 shape-(1,) ``quality.label`` (1 good / 0 bad), ``quality.score`` (min-max
normalised consensus score of its demonstration) and ``quality.strength`` (trajectory consensus strength).
``quality.label`` is its demonstration's label, or with ``segments`` 0 only on the departure of a bad demonstration
(``segments.departures``: from the margin before its most surprising stretch of actions to its end) and 1 on its
frames before; ``quality.score`` and ``quality.strength`` stay per demonstration.
The new dataset's ``meta/quality/`` holds ``episodes.parquet`` (per-episode table), ``good_episodes.json``
(for ``lerobot-train --dataset.episodes=[...]``), ``histogram.png`` and ``summary.txt``.

Labelling modes (the per-demonstration value that the binary ``rule`` thresholds, higher = better):

- ``score``: the consensus score (paper 3.3);
- ``consensus``: minus the trajectory consensus distance (neighbour-consensus outliers are bad);
- ``combined``: z(score) - z(consensus distance), both robustly standardised over the dataset (median and
  normal-consistent MAD, so corrupted demos cannot shrink either term).

Defaults (``statistic`` ``top_cluster`` for the score, ``clipped`` for the consensus values, ``k=3``, ``tail=1/3``,
same-start neighbours excluded) were chosen in ``benchmarks/label_quality.py`` and
``benchmarks/label_quality_scarce.py`` (few good demos among many bad); ``OLD_DEFAULTS`` gives the labels of the paper's mu / sigma rule before.
"""

import json
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from lerobot.datasets.dataset_tools import add_features
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.utils.constants import HF_LEROBOT_HOME
from tqdm import tqdm

from lerobot_contrastive.annotation.consensus import (
    DEFAULT_LENGTH,
    DEFAULT_NEIGHBORS,
    DEFAULT_TAIL,
    consensus,
    embed_trajectories,
)
from lerobot_contrastive.annotation.pose_from_image import states_from_images
from lerobot_contrastive.annotation.segments import DEFAULT_MARGIN, DEFAULT_OFFSET, departures
from lerobot_contrastive.pusht import block_pose_from_keypoints
from lerobot_contrastive.annotation.scoring import (
    DEFAULT_K,
    CONSENSUS_STATISTIC,
    DEFAULT_STATISTIC,
    KEYPOINTS,
    MAD_TO_STD,
    REWARD,
    SIM_STATE,
    Threshold,
    normalise,
    score_episodes,
    threshold,
)
from lerobot_contrastive.data.parquet_columns import read_columns


MODES = ("score", "consensus", "combined")
AGENT = "observation.state"
QUALITY_DIR = "meta/quality"
QUALITY_FEATURE = {"dtype": "float32", "shape": (1,), "names": None}
# The old label defaults (paper's mu / sigma, k = 1.6, whole trajectories, twins counted as neighbours).
OLD_DEFAULTS = {"statistic": "mean_std", "k": 1.6, "tail": 1.0, "exclude_same_start": False}


def default_statistic(mode: str) -> str:
    """The statistic of `mode`'s value when none is given (scoring.DEFAULT_STATISTIC, CONSENSUS_STATISTIC)."""
    return DEFAULT_STATISTIC if mode == "score" else CONSENSUS_STATISTIC


def annotate_frames(
    frames: dict[str, np.ndarray],
    mode: str = "score",
    rule: str = "lower_outliers",
    k: float = DEFAULT_K,
    frame: str = "last",
    n_neighbors: int = DEFAULT_NEIGHBORS,
    length: int = DEFAULT_LENGTH,
    statistic: str | None = None,
    tail: float = DEFAULT_TAIL,
    exclude_same_start: bool = True,
) -> tuple[pd.DataFrame, Threshold]:
    """Per-episode annotation of per-frame columns (see ``scoring.score_episodes``; ``observation.state``
    (N, 2) is also needed for the trajectory consensus). ``statistic``, ``k``, ``rule``: the binary label
    (``scoring.threshold``); ``tail``, ``length``, ``n_neighbors``, ``exclude_same_start``: the trajectory
    consensus (``consensus.consensus``).

    Returns a table with one row per episode (episode_index, score, coverage, alignment_deg, score_norm,
    consensus_distance, strength, value, label) and the threshold applied to ``value`` (the mode's
    per-demonstration value, see the module docstring).
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if AGENT not in frames:
        raise KeyError(f"trajectory consensus needs the agent path {AGENT!r}")
    scores = score_episodes(frames, frame=frame)
    score_norm = normalise(scores.score)
    if SIM_STATE in frames:
        block_pose = np.asarray(frames[SIM_STATE], dtype=np.float64)[:, 2:5]
    elif KEYPOINTS in frames:
        block_pose = block_pose_from_keypoints(np.asarray(frames[KEYPOINTS], dtype=np.float64))
    else:
        block_pose = None
    embedding = embed_trajectories(frames["episode_index"], block_pose, frames[AGENT], length=length, tail=tail)
    start = embed_trajectories(frames["episode_index"], block_pose, frames[AGENT], length=1)
    score_good = threshold(scores.score, k=k, rule=rule, statistic=statistic or DEFAULT_STATISTIC).good
    cons = consensus(embedding, score_good, score_norm, n_neighbors, start=start if exclude_same_start else None)
    if mode == "score":
        value = scores.score
    elif mode == "consensus":
        value = -cons.distance
    else:
        value = _robust_z(scores.score) - _robust_z(cons.distance)
    thr = threshold(value, k=k, rule=rule, statistic=statistic or default_statistic(mode))
    table = pd.DataFrame(
        {
            "episode_index": scores.episode_index.astype(np.int64),
            "score": scores.score,
            "coverage": scores.coverage,
            "alignment_deg": scores.alignment_deg,
            "score_norm": score_norm,
            "consensus_distance": cons.distance,
            "strength": cons.strength,
            "value": value,
            "label": thr.good.astype(np.int64),
        }
    )
    return table, thr


def _robust_z(x: np.ndarray) -> np.ndarray:
    """(x - median) / (1.4826 MAD); the std when MAD is 0; zeros when all equal."""
    center = np.median(x)
    scale = MAD_TO_STD * np.median(np.abs(x - center)) or x.std()
    return (x - center) / scale if scale > 0 else np.zeros_like(x)


@dataclass(frozen=True)
class AnnotationResult:
    """What ``annotate_dataset`` wrote: the new dataset's root and repo id, per-episode table, threshold."""

    repo_id: str
    root: Path
    episodes: pd.DataFrame
    threshold: Threshold
    mode: str
    summary: str

    @property
    def good_episodes(self) -> list[int]:
        return self.episodes.loc[self.episodes["label"] == 1, "episode_index"].tolist()


def annotate_dataset(
    repo_id: str,
    root: Path | str | None = None,
    new_repo_id: str | None = None,
    new_root: Path | str | None = None,
    mode: str = "score",
    rule: str = "lower_outliers",
    k: float = DEFAULT_K,
    frame: str = "last",
    n_neighbors: int = DEFAULT_NEIGHBORS,
    length: int = DEFAULT_LENGTH,
    push_to_hub: bool = False,
    statistic: str | None = None,
    tail: float = DEFAULT_TAIL,
    exclude_same_start: bool = True,
    pose_from_images: bool = False,
    segments: bool = False,
    segment_offset: float = DEFAULT_OFFSET,
    segment_margin: int = DEFAULT_MARGIN,
) -> AnnotationResult:
    """Annotate the dataset at ``root`` into a new dataset at ``new_root`` (must not exist).

    Written into a temporary sibling of ``new_root`` and renamed when complete, so an interrupted or
    failed run leaves nothing behind. Paths default to ``$HF_LEROBOT_HOME/<repo id>`` as in
    ``lerobot-edit-dataset``; ``new_repo_id`` defaults to ``<repo_id>_annotated``.
    ``pose_from_images``: a dataset without block pose (the hub's image schemas) is scored from the block pose
    fitted to its frames (``pose_from_image.states_from_images``) instead of from ``next.reward`` alone.
    ``segments``: per-frame labels within bad demonstrations (``segment_labels``); the per-episode table gains
    ``departure_start`` (first bad frame of the episode, -1 when good), ``departure_evidence`` (nats) and
    ``departure_located`` (False for good demos and for bad ones labelled bad whole).
    """
    new_repo_id = new_repo_id or f"{repo_id}_annotated"
    root = (Path(root) if root else HF_LEROBOT_HOME / repo_id).resolve()
    new_root = (Path(new_root) if new_root else HF_LEROBOT_HOME / new_repo_id).resolve()
    if not (root / "meta" / "info.json").exists():
        raise FileNotFoundError(f"no LeRobotDataset at {root} (meta/info.json missing); import it first")
    if new_root == root:
        raise ValueError(f"annotation never works in place: new_root equals root ({root})")
    if new_root.exists():
        raise FileExistsError(f"{new_root} already exists; choose another --new_root")

    steps = tqdm(total=5, desc="annotate", unit="step")
    steps.set_postfix_str("read")
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    if any(name.startswith("quality.") and name != "quality.corrupted" for name in meta.features):
        raise ValueError(f"{root} is already annotated (has quality.* features)")
    frames = read_columns(root, ["index", "episode_index", AGENT, SIM_STATE, KEYPOINTS, REWARD, "action"])
    source = score_source(frames)
    if pose_from_images and SIM_STATE not in frames and KEYPOINTS not in frames:
        frames[SIM_STATE] = states_from_images(
            LeRobotDataset(repo_id, root=root), frames["episode_index"], frames[AGENT], frames["action"]
        )
        source = "block pose fitted to the frames"
    steps.update()

    steps.set_postfix_str("score")
    table, thr = annotate_frames(frames, mode, rule, k, frame, n_neighbors, length, statistic, tail, exclude_same_start)
    row = pd.Index(table["episode_index"]).get_indexer(frames["episode_index"])
    label = table["label"].to_numpy(np.float32)[row]
    summary = _summary(table, thr, mode, source=source)
    if segments:
        label, table = segment_labels(frames, table, segment_offset, segment_margin)
        summary += "\n" + _segment_summary(table, label, row)
    per_frame = {
        "quality.label": label,
        "quality.score": table["score_norm"].to_numpy(np.float32)[row],
        "quality.strength": table["strength"].to_numpy(np.float32)[row],
    }
    steps.update()

    tmp = new_root.parent / f".{new_root.name}.partial-{uuid.uuid4().hex[:8]}"
    new_root.parent.mkdir(parents=True, exist_ok=True)
    try:
        steps.set_postfix_str("write")
        dataset = LeRobotDataset(repo_id, root=root)
        add_features(
            dataset,
            {name: (values[:, None], dict(QUALITY_FEATURE)) for name, values in per_frame.items()},
            output_dir=tmp,
            repo_id=new_repo_id,
        )
        steps.update()
        steps.set_postfix_str("report")
        _write_reports(tmp / QUALITY_DIR, table, thr, mode, summary)
        steps.update()
        tmp.rename(new_root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    steps.set_postfix_str("push" if push_to_hub else "done")
    if push_to_hub:
        LeRobotDataset(new_repo_id, root=new_root).push_to_hub(tags=["consensus-annotation"])
    steps.update()
    steps.close()
    return AnnotationResult(new_repo_id, new_root, table, thr, mode, summary)


def segment_labels(
    frames: dict[str, np.ndarray], table: pd.DataFrame, offset: float = DEFAULT_OFFSET, margin: int = DEFAULT_MARGIN
) -> tuple[np.ndarray, pd.DataFrame]:
    """Per-frame labels (N,) float32 of ``frames`` (``episode_index``, ``action`` (N, 2) px) from the per-episode
    ``table`` of ``annotate_frames``: 0 on the departure of each bad demonstration, 1 elsewhere; and the table with
    ``departure_start`` / ``departure_evidence`` / ``departure_located`` columns (``segments.departures``)."""
    if "action" not in frames:
        raise KeyError("segment labels need the per-frame 'action' column")
    row = pd.Index(table["episode_index"]).get_indexer(frames["episode_index"])
    found = departures(frames["episode_index"], frames["action"], table["label"].to_numpy()[row] == 0, offset, margin)
    where = pd.Index(found.episode_index).get_indexer(table["episode_index"])
    located = (found.start >= 0) & (found.evidence > found.threshold)
    table = table.assign(departure_start=found.start[where], departure_evidence=found.evidence[where],
                         departure_located=located[where])  # fmt: skip
    return (~found.bad).astype(np.float32), table


def _segment_summary(table: pd.DataFrame, label: np.ndarray, row: np.ndarray) -> str:
    in_bad = table["label"].to_numpy()[row] == 0
    return (f"segments: {int((label == 0).sum())} of the {int(in_bad.sum())} frames of bad demonstrations labelled "
            f"bad; departures located in {int(table['departure_located'].sum())} of {int((table['label'] == 0).sum())} "
            "bad demonstrations (the others stay bad whole)")  # fmt: skip


def score_source(frames: dict[str, np.ndarray]) -> str:
    """Which feature the block pose / coverage comes from."""
    return next((name for name in (SIM_STATE, KEYPOINTS, REWARD) if name in frames), "none")


def _summary(table: pd.DataFrame, thr: Threshold, mode: str, source: str) -> str:
    good = int(table["label"].sum())
    score = table["score"]
    return "\n".join(
        [
            f"demonstrations: {len(table)}  good: {good}  bad: {len(table) - good}",
            f"mode: {mode}  rule: {thr.rule}  statistic: {thr.statistic}  k: {thr.k}  source: {source}",
            f"labelled value: center={thr.mu:.4f}  scale={thr.sigma:.4f}  threshold={thr.threshold:.4f}",
            f"score: mean={score.mean():.4f}  std={score.std(ddof=0):.4f}  min={score.min():.4f}  "
            f"max={score.max():.4f}",
            f"strength: mean={table['strength'].mean():.3f}  min={table['strength'].min():.3f}",
        ]
    )


def train_episodes_flag(episodes: list[int]) -> str:
    """The ``lerobot-train`` option that trains on these episodes only."""
    return f"--dataset.episodes=[{','.join(str(e) for e in episodes)}]"


def _write_reports(out: Path, table: pd.DataFrame, thr: Threshold, mode: str, summary: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    table.to_parquet(out / "episodes.parquet", index=False)
    good = table.loc[table["label"] == 1, "episode_index"].tolist()
    (out / "good_episodes.json").write_text(json.dumps(good))
    (out / "summary.txt").write_text(summary + "\n")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(table["value"], bins=40, color="0.6")
    ax.axvline(thr.mu, color="k", label=f"center ({thr.statistic}) = {thr.mu:.3f}")
    ax.axvline(thr.threshold, color="r", ls="--", label=f"threshold ({thr.rule}, k={thr.k}) = {thr.threshold:.3f}")
    ax.set_xlabel("score" if mode == "score" else f"{mode} value")
    ax.set_ylabel("demonstrations")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "histogram.png", dpi=100)
    plt.close(fig)
