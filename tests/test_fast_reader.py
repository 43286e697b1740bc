"""The cached-column dataset reader (data/fast_reader.py) against LeRobot's own reader: identical batches, byte for
byte, on the real demos with the policy's delta timestamps; images, episode subsets, spawned DataLoader workers (as
lerobot-train's), the switch and the version guard."""

import functools
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lerobot.datasets import resolve_delta_timestamps
from lerobot.datasets import lerobot_dataset
from lerobot.datasets.dataset_reader import DatasetReader
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_contrastive.annotation.annotate import annotate_dataset
from lerobot_contrastive.data import fast_reader
from lerobot_contrastive.data.zarr_import import import_zarr
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig

EPISODES = [0, 1, 2, 50, 120, 205]


@pytest.fixture(scope="module")
def annotated(pusht_zarr, tmp_path_factory):
    """Six real demos, imported and annotated (state + keypoints + quality.* columns)."""
    root = tmp_path_factory.mktemp("fast_reader")
    import_zarr(pusht_zarr, "local/fr", root / "raw", episodes=EPISODES)
    annotate_dataset("local/fr", root / "raw", "local/fr_annotated", root / "annotated")
    return root / "annotated"


def _dataset(repo_id, root, fast: bool, **kwargs) -> LeRobotDataset:
    """The dataset with the policy's delta timestamps, read by the cached-column reader or by LeRobot's own."""
    meta = LeRobotDataset(repo_id, root=root).meta
    fast_reader.install() if fast else fast_reader.uninstall()
    try:
        dataset = LeRobotDataset(repo_id, root=root, delta_timestamps=resolve_delta_timestamps(
            ContrastiveConsistencyConfig(), meta), **kwargs)  # fmt: skip
    finally:
        fast_reader.install()
    assert isinstance(dataset.reader, fast_reader.CachedColumnReader) == fast
    return dataset


def _batches(dataset: LeRobotDataset, n: int = 3, batch_size: int = 16, **loader) -> list[dict]:
    """The first n shuffled DataLoader batches (seeded)."""
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=True, generator=torch.Generator().manual_seed(0), **loader
    )
    return [batch for _, batch in zip(range(n), loader, strict=False)]


def _pair(repo_id, root, n: int = 3, batch_size: int = 16, **kwargs) -> tuple[list[dict], list[dict]]:
    """The same batches read by LeRobot's reader and by the cached-column one."""
    return tuple(_batches(_dataset(repo_id, root, fast, **kwargs), n, batch_size) for fast in (False, True))


def _assert_identical(stock: list[dict], fast: list[dict]) -> None:
    for a, b in zip(stock, fast, strict=True):
        assert list(a) == list(b)
        for key, value in a.items():
            if isinstance(value, torch.Tensor):
                assert value.dtype == b[key].dtype and value.shape == b[key].shape, key
                assert torch.equal(value, b[key]), key
            else:
                assert value == b[key], key


def test_batches_equal_the_stock_reader_on_the_real_demos(annotated):
    stock, fast = _pair("local/fr_annotated", annotated)
    _assert_identical(stock, fast)
    # The windows really were read: 16 actions per sample, padding flags past the episode end.
    assert stock[0]["action"].shape == (16, 16, 2) and "action_is_pad" in stock[0]
    assert {"quality.label", "quality.score"} <= set(stock[0])


def test_an_episode_subset_reads_through_the_relative_index(annotated):
    dataset = _dataset("local/fr_annotated", annotated, fast=True, episodes=[1, 4])
    assert dataset.reader._absolute_to_relative_idx is not None
    _assert_identical(*_pair("local/fr_annotated", annotated, episodes=[1, 4]))
    assert set(torch.cat([b["episode_index"] for b in _batches(dataset, n=10)]).tolist()) == {1, 4}


def test_image_columns_keep_the_stock_path_and_equal_it(pusht_zarr, tmp_path):
    import_zarr(pusht_zarr, "local/fr_img", tmp_path / "img", episodes=[3], schema="image")
    stock, fast = _pair("local/fr_img", tmp_path / "img", n=1, batch_size=4)
    _assert_identical(stock, fast)
    assert stock[0]["observation.image"].shape == (4, 2, 3, 96, 96)
    dataset = _dataset("local/fr_img", tmp_path / "img", fast=True)
    assert "observation.image" not in fast_reader._columns(dataset.reader)


def _record_reader_class(path: Path, worker_id: int) -> None:
    path.write_text(type(torch.utils.data.get_worker_info().dataset.reader).__name__)


def test_spawned_dataloader_workers_read_with_the_cached_reader(annotated, tmp_path):
    """lerobot-train's workers are spawned (`dataloader_multiprocessing_context="spawn"`): they unpickle the reader
    by its class, so they read through the cache too, with the stock reader's batches."""
    record = tmp_path / "worker_reader.txt"
    dataset = _dataset("local/fr_annotated", annotated, fast=True)
    spawned = _batches(dataset, n=2, num_workers=1, multiprocessing_context="spawn",
                       worker_init_fn=functools.partial(_record_reader_class, record))  # fmt: skip
    assert record.read_text() == "CachedColumnReader"
    _assert_identical(_batches(_dataset("local/fr_annotated", annotated, fast=False), n=2), spawned)


def test_the_cache_is_rebuilt_for_a_new_hf_dataset(annotated):
    dataset = _dataset("local/fr_annotated", annotated, fast=True)
    dataset[0]
    first = fast_reader._columns(dataset.reader)
    assert first["action"].shape == (dataset.num_frames, 2)
    dataset.reader.load_and_activate()
    assert fast_reader._columns(dataset.reader) is not first


def test_install_is_guarded_by_version_and_switch(monkeypatch):
    monkeypatch.setenv(fast_reader.SWITCH, "0")
    fast_reader.uninstall()
    assert not fast_reader.install() and lerobot_dataset.DatasetReader is DatasetReader
    monkeypatch.setenv(fast_reader.SWITCH, "1")
    monkeypatch.setattr(fast_reader.importlib.metadata, "version", lambda name: "0.7.0")
    assert not fast_reader.install() and lerobot_dataset.DatasetReader is DatasetReader
    monkeypatch.undo()
    assert fast_reader.install() and lerobot_dataset.DatasetReader is fast_reader.CachedColumnReader


def test_the_plugin_entry_module_installs_it_unless_switched_off():
    code = "import lerobot_policy_contrastive; from lerobot.datasets import lerobot_dataset as m; " \
           "print(m.DatasetReader.__name__)"  # fmt: skip
    on = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    off = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, fast_reader.SWITCH: "0"}).stdout.strip()  # fmt: skip
    assert (on, off) == ("CachedColumnReader", "DatasetReader")
