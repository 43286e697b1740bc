"""A cheap read path for LeRobot 0.6.1's dataset reader: numeric columns cached once as tensors.

`DatasetReader` (lerobot/datasets/dataset_reader.py) answers every frame with one row read plus, for each
delta-timestamp key, `torch.stack(hf_dataset[key][indices])`. With `datasets` 4.x each `hf_dataset[key]` builds a
`Column` that deep-copies the dataset's `Features`, and each row read formats every column through
`hf_transform_to_torch`: ~4.4 ms per Push-T frame, ~0.3 s per batch of 64, so a DataLoader worker costs about as
much CPU as the training step it feeds (upstream: huggingface/lerobot#2549 and #2895, column-first
`_query_hf_dataset` slower than row-first; the fix there is still open in 0.6.1).

`install()` makes `LeRobotDataset` build its readers as `CachedColumnReader`, a `DatasetReader` whose two read
methods index tensors made ONCE per reader from each whole numeric column through the stock conversion (one
`hf_transform_to_torch` call over all rows), so values, dtypes and shapes are byte for byte the stock reader's
(tests/test_fast_reader.py checks whole batches against the stock reader on the real demos). Image columns (PIL
frames in parquet) and video keys keep the stock path; so does every other step of `get_item` (padding, video
decoding, image transforms, depth units, the task string). A subclass, not patched methods, because lerobot-train's
DataLoader workers are spawned: they unpickle the reader by its class, which imports this module (and the package)
in the worker. It is installed on import of the package (LeRobot's plugin discovery imports it in lerobot-train
before the dataset is built), only for the LeRobot version it was written against, and
`LEROBOT_CONTRASTIVE_FAST_READER=0` switches it off.

The reader is also where the plugin first sees an episode selection (lerobot-train's `--dataset.episodes`): LeRobot
0.6.1 only logs a warning for indices the dataset does not have, finds them missing from the local files and goes
to the Hub for them (offline: "Cannot reach https://huggingface.co/api/datasets/<repo id>/refs"), so
`CachedColumnReader` stops first with the indices and the dataset's range (`check_episodes`; docs/upstream.md).
"""

import importlib.metadata
import logging
import os

import torch
from lerobot.datasets import lerobot_dataset
from lerobot.datasets.dataset_reader import DatasetReader

# The LeRobot release whose `DatasetReader.get_item` / `_query_hf_dataset` the subclass below relies on.
PATCHED_LEROBOT = "0.6.1"
SWITCH = "LEROBOT_CONTRASTIVE_FAST_READER"


def enabled() -> bool:
    """True unless `LEROBOT_CONTRASTIVE_FAST_READER` is set to 0 / false / off."""
    return os.environ.get(SWITCH, "1").strip().lower() not in ("0", "false", "off", "no")


def install() -> bool:
    """Makes LeRobotDataset build `CachedColumnReader`s (idempotent); False, with a log line, on another LeRobot
    version or when switched off."""
    if not enabled():
        return False
    version = importlib.metadata.version("lerobot")
    if version != PATCHED_LEROBOT:
        logging.info("fast_reader: LeRobot %s is not %s; keeping its own dataset reader", version, PATCHED_LEROBOT)
        return False
    lerobot_dataset.DatasetReader = CachedColumnReader
    return True


def uninstall() -> None:
    """LeRobotDataset builds LeRobot's own readers again (readers made before keep their class)."""
    lerobot_dataset.DatasetReader = DatasetReader


def _cache(reader: DatasetReader) -> tuple:
    """(tensor columns, the dataset's other columns as one view or None) of `reader.hf_dataset`, built once.

    Tensor columns: each stacked into a (num_frames, ...) tensor; built on first use and rebuilt when the reader
    loads another hf_dataset; DataLoader workers build their own. Image columns are not stacked (decoding every
    frame would cost what the cache saves), nor is any column whose stock conversion gives something other than
    tensors (strings, nested dicts); they are read per frame through the view, made once (a `select_columns` per
    frame would cost a dataset copy per frame).
    """
    cache = reader.__dict__.get("_fast_columns")
    if cache is not None and cache[0] is reader.hf_dataset:
        return cache[1:]
    dataset = reader.hf_dataset
    candidates = [key for key, ft in dataset.features.items() if type(ft).__name__ not in ("Image", "Video")]
    # One formatted read of all rows (the stock `hf_transform_to_torch`, batched), not one per frame.
    table = dataset.select_columns(candidates)[:] if candidates and len(dataset) else {}
    columns = {key: torch.stack(v) for key, v in table.items() if all(isinstance(x, torch.Tensor) for x in v)}
    others = [key for key in dataset.column_names if key not in columns]
    reader._fast_columns = (dataset, columns, dataset.select_columns(others) if others else None)
    return reader._fast_columns[1:]


def _columns(reader: DatasetReader) -> dict[str, torch.Tensor]:
    """The cached tensor columns (see `_cache`), also while `CachedColumnReader.get_item` runs."""
    if isinstance(reader.hf_dataset, _CachedRow):
        return reader.hf_dataset.columns
    return _cache(reader)[0]


def _relative(reader: DatasetReader, indices: list[int]) -> list[int]:
    mapping = reader._absolute_to_relative_idx
    return indices if mapping is None else [mapping[i] for i in indices]


class _CachedRow:
    """Stands in for `hf_dataset` inside one stock `get_item` call: its row read `hf_dataset[idx]` returns the
    cached tensor values plus the stock row read of the other (image) columns from their view; every other
    attribute is the real dataset's."""

    def __init__(self, hf_dataset, columns: dict[str, torch.Tensor], others):
        self._hf_dataset, self.columns, self._others = hf_dataset, columns, others

    def __getitem__(self, idx):
        if not isinstance(idx, int):
            return self._hf_dataset[idx]
        row = self._others[idx] if self._others is not None else {}
        return {key: row[key] if key in row else self.columns[key][idx] for key in self._hf_dataset.column_names}

    def __getattr__(self, name):
        return getattr(self._hf_dataset, name)


def check_episodes(meta, episodes: list[int] | None) -> None:
    """A ValueError naming the `episodes` (a selection, None: all) that the dataset of `meta` does not have."""
    if episodes is None:
        return
    total = meta.total_episodes
    unknown = sorted({int(e) for e in episodes if not 0 <= int(e) < total})
    if unknown:
        shown = ", ".join(str(e) for e in unknown[:10]) + (", ..." if len(unknown) > 10 else "")
        has = f"its {total} episodes are 0..{total - 1}" if total else "it has no episodes"
        raise ValueError(
            f"--dataset.episodes names episodes [{shown}] that the dataset {meta.repo_id} at {meta.root} does not "
            f"have: {has}; pass indices in that range (lerobot-edit-dataset renumbers the episodes it keeps from 0, "
            "so a list from before an edit names other demonstrations)."
        )


class CachedColumnReader(DatasetReader):
    """`DatasetReader` with numeric columns read from tensors cached once (see the module docstring); an episode
    selection the dataset does not have is an error (`check_episodes`)."""

    def __init__(self, meta, root, episodes, *args, **kwargs):
        check_episodes(meta, episodes)
        super().__init__(meta, root, episodes, *args, **kwargs)

    def get_item(self, idx) -> dict:
        """The stock `get_item`, with the frame's own row read from the cached columns (same keys, order, values)."""
        columns, others = _cache(self)
        real = self.hf_dataset
        self.hf_dataset = _CachedRow(real, columns, others)
        try:
            return super().get_item(int(idx))
        finally:
            self.hf_dataset = real

    def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
        """(len(indices), ...) stacks per key, as the stock method; numeric keys from the cached tensors."""
        columns = _columns(self)
        result, rest = {}, {}
        for key, indices in query_indices.items():
            if key in self._meta.video_keys:
                continue
            if key in columns:
                result[key] = columns[key][torch.tensor(_relative(self, indices), dtype=torch.long)]
            else:
                rest[key] = indices
        if rest:
            result |= super()._query_hf_dataset(rest)
        return result
