"""Checks, when training starts, that a dataset's labels can train what was asked: each a one-line error naming
what is wrong and the fix, raised before any step (`make_annotation_step`, policy/processor_contrastive_consistency.py).

- `check_quality_record`: the annotation's record in `meta/quality/` (`episodes.parquet`, the per-episode table,
  and `good_episodes.json`, the list that good-only training passes as `--dataset.episodes`) must describe this
  dataset's episodes and agree with its per-frame `quality.label` (a demo is good when all its frames are).
  Training reads the per-frame `quality.*` columns, which travel with their frames through LeRobot's dataset tools;
  the record does not: `lerobot-edit-dataset` renumbers the episodes it keeps and writes no `meta/quality/`, so a
  record copied back after an edit, or from another dataset, names other demonstrations.
- `check_both_classes`: a labelled mode (`contrastive.mode=binary|continuous`) contrasts good with bad frames, so
  it needs at least one of each: good when the quality it reads (`quality.label`, or `contrastive.score_feature`
  in continuous mode) is >= `labels.GOOD_THRESHOLD`, as the contrast splits them.
"""

import json
from pathlib import Path

import numpy as np
import pandas as pd

from lerobot_contrastive.annotation.labels import GOOD_THRESHOLD
from lerobot_contrastive.data.parquet_columns import data_files, read_columns

RECORD = Path("meta") / "quality"


def episode_list(episodes) -> str:
    """Episode indices as a short text: `0..5` when contiguous, else the first few."""
    values = sorted(int(e) for e in episodes)
    if not values:
        return "none"
    if values == list(range(values[0], values[-1] + 1)) and len(values) > 2:
        return f"{values[0]}..{values[-1]}"
    return str(values[:12])[:-1] + (", ...]" if len(values) > 12 else "]")


def per_episode(root: Path | str, feature: str, reduce: str | list[str] = "mean") -> pd.Series | pd.DataFrame | None:
    """The `reduce` ("mean", "min", "max", or a list of them: a column each) of the per-frame `feature` of each
    episode (indexed by episode index); None without that column."""
    if not data_files(root):
        return None
    columns = read_columns(root, ["episode_index", feature])
    if feature not in columns or "episode_index" not in columns:
        return None
    values = np.asarray(columns[feature], dtype=np.float64).reshape(len(columns[feature]), -1)[:, 0]
    return pd.Series(values).groupby(np.asarray(columns["episode_index"]).reshape(-1)).agg(reduce)


def check_quality_record(root: Path | str) -> None:
    """A ValueError when `root/meta/quality/` does not describe the dataset at `root` (see the module docstring);
    nothing when the dataset has no record."""
    root = Path(root)
    table_file = root / RECORD / "episodes.parquet"
    good_file = root / RECORD / "good_episodes.json"
    if not table_file.exists() and not good_file.exists():
        return
    if not data_files(root):
        return
    dataset_episodes = set(np.unique(read_columns(root, ["episode_index"])["episode_index"]).tolist())
    # A demo is good by its frames when every frame is: segment labels (`--segments`) mark a bad demo's frames good
    # up to its departure, and the record keeps the demo's own label.
    labels = per_episode(root, "quality.label", reduce="min")
    good_by_frames = None if labels is None else {int(e) for e, v in labels.items() if v >= GOOD_THRESHOLD}
    fix = (
        f"delete {root / RECORD} (training reads the per-frame quality.* columns, which are this dataset's own"
        + (
            f"; the good episodes by them: --dataset.episodes=[{','.join(str(e) for e in sorted(good_by_frames))}])"
            if good_by_frames is not None
            else "; this dataset has none)"
        )
        + ", or annotate this dataset's unannotated source anew with lerobot-contrastive-annotate"
    )
    where = f"the annotation record {root / RECORD} does not describe the dataset at {root}"
    cause = "(a record copied from another dataset, or the dataset edited after annotation: lerobot-edit-dataset " \
            "renumbers the episodes it keeps and writes no meta/quality/)"  # fmt: skip
    good_recorded = None
    if table_file.exists():
        table = pd.read_parquet(table_file, columns=["episode_index", "label"])
        recorded = set(table["episode_index"].astype(int).tolist())
        if recorded != dataset_episodes:
            raise ValueError(
                f"{where}: its episodes.parquet labels {len(recorded)} episodes ({episode_list(recorded)}), the "
                f"dataset has {len(dataset_episodes)} ({episode_list(dataset_episodes)}) {cause}: {fix}."
            )
        good_recorded = {int(e) for e in table.loc[table["label"] >= GOOD_THRESHOLD, "episode_index"]}
        if good_by_frames is not None and good_recorded != good_by_frames:
            differ = sorted(good_recorded ^ good_by_frames)
            raise ValueError(
                f"{where}: its episodes.parquet labels {len(good_recorded)} of {len(recorded)} episodes good, the "
                f"dataset's per-frame quality.label {len(good_by_frames)}; they differ on episodes "
                f"{episode_list(differ)} {cause}: {fix}."
            )
    if good_file.exists():
        listed = {int(e) for e in json.loads(good_file.read_text())}
        reference = good_by_frames if good_by_frames is not None else good_recorded
        if unknown := listed - dataset_episodes:
            detail = (f"names episodes {episode_list(unknown)} that the dataset ({len(dataset_episodes)} episodes, "
                      f"{episode_list(dataset_episodes)}) does not have")  # fmt: skip
        elif reference is not None and listed != reference:
            detail = (f"lists {len(listed)} good episodes ({episode_list(listed)}), the dataset's labels "
                      f"{len(reference)} ({episode_list(reference)})")  # fmt: skip
        else:
            return
        raise ValueError(f"{where}: its good_episodes.json {detail} {cause}: {fix}.")


def check_both_classes(root: Path | str, feature: str, mode: str) -> None:
    """A ValueError when every demonstration of the dataset at `root` is on one side of GOOD_THRESHOLD in `feature`
    (the quality that `contrastive.mode=mode` reads): nothing to contrast. The classes are the frames' (segment
    labels mark part of a demonstration bad); a demonstration counts as good when every frame of it is."""
    quality = per_episode(root, feature, reduce=["min", "max"])
    if quality is None or len(quality) == 0:
        return
    good = int((quality["min"] >= GOOD_THRESHOLD).sum())
    bad = len(quality) - good
    any_good_frame = bool((quality["max"] >= GOOD_THRESHOLD).any())
    if any_good_frame and bad:
        return
    side = "good" if any_good_frame else "bad"
    if feature == "quality.label":
        relabel = (f"with a {'tighter threshold (a smaller' if good else 'looser threshold (a larger'} --k, or another "
                   "--statistic such as --statistic=mean_std, in lerobot-contrastive-annotate)")  # fmt: skip
    else:
        relabel = (f"(lerobot-contrastive-annotate normalises `{feature}` over the demonstrations it scores "
                   "together), or read another --policy.contrastive.score_feature")  # fmt: skip
    raise ValueError(
        f"`--policy.contrastive.mode={mode}` contrasts good with bad demonstrations, but all {len(quality)} "
        f"demonstrations of the dataset at {root} are {side} ({good} good, {bad} bad by `{feature}` >= "
        f"{GOOD_THRESHOLD}): annotate its unannotated source again into a new dataset {relabel}, or train without "
        "labels: `--policy.contrastive.mode=off`" + (" (all good: that is the good-only recipe)." if good else ".")
    )
