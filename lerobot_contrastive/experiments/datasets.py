"""The comparison's datasets, made with the project's and LeRobot's console scripts (each step resumable).

clean            the source demos (`lerobot-contrastive-import` of the zarr, or simulated episodes);
subset           a seeded third of them (`lerobot-edit-dataset delete_episodes` of the others);
copies           that third corrupted with OU action noise and re-simulated (`lerobot-contrastive-corrupt --p=1`);
clean_flagged    the clean demos with `quality.corrupted` = false (`lerobot-contrastive-corrupt --p=0`);
mixed            clean_flagged + copies (`lerobot-edit-dataset merge`): setting (b), corrupted copies APPENDED
                 after the originals, so both the clean original and its corrupted copy are in the data;
*_annotated      consensus labels (`lerobot-contrastive-annotate`), read by the contrastive modes and good-only.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CORRUPT_FRACTION = 1 / 3


@dataclass(frozen=True)
class DatasetRef:
    repo_id: str
    root: Path

    @property
    def good_episodes(self) -> list[int]:
        """Consensus-good episode indices written by `lerobot-contrastive-annotate`."""
        return json.loads((self.root / "meta" / "quality" / "good_episodes.json").read_text())

    def num_episodes(self) -> int:
        return json.loads((self.root / "meta" / "info.json").read_text())["total_episodes"]


def corrupted_subset(n_episodes: int, seed: int) -> list[int]:
    """Sorted indices of the round(n / 3) episodes that get a corrupted copy (deterministic in `seed`)."""
    rng = np.random.default_rng(seed)
    size = max(1, round(n_episodes * CORRUPT_FRACTION))
    return sorted(int(i) for i in rng.choice(n_episodes, size, replace=False))


def _make(ref: DatasetRef, run: Callable[[list[str], str], None], cmd: list[str], atomic: bool) -> DatasetRef:
    """Runs `cmd` unless `ref` exists. Non-atomic writers (lerobot-edit-dataset) write to a temporary root."""
    if ref.root.exists():
        return ref
    target = ref.root.with_name(ref.root.name + ".partial") if not atomic else ref.root
    shutil.rmtree(target, ignore_errors=True)
    run([arg.replace("{ROOT}", str(target)) for arg in cmd], f"data_{ref.root.name}")
    if not atomic:
        target.rename(ref.root)
    return ref


def prepare_datasets(
    data_dir: Path,
    run: Callable[[list[str], str], None],
    zarr_path: Path | None = None,
    simulate: tuple[int, int] | None = None,
    seed: int = 0,
) -> dict[str, DatasetRef]:
    """Makes (or finds) every dataset of the grid under `data_dir`; `run(cmd, log_name)` executes a command line.

    Source: `zarr_path` (the 206 real demos) or `simulate` = (n_episodes, steps) scripted gym-pusht episodes.
    """
    refs = {
        name: DatasetRef(f"local/cmp_{name}", data_dir / name)
        for name in ("clean", "subset", "copies", "clean_flagged", "mixed", "clean_annotated", "mixed_annotated")
    }
    clean = refs["clean"]
    if not clean.root.exists():
        if zarr_path is not None:
            run(["lerobot-contrastive-import", f"--zarr_path={zarr_path}", f"--repo_id={clean.repo_id}",
                 f"--root={clean.root}"], "data_clean")  # fmt: skip
        elif simulate is not None:
            from lerobot_contrastive.data.simulated import simulate_episodes
            from lerobot_contrastive.data.zarr_import import write_pusht_dataset

            write_pusht_dataset(simulate_episodes(*simulate, seed=seed), clean.repo_id, clean.root)
        else:
            raise ValueError("give a source: zarr_path or simulate")
    n = clean.num_episodes()
    keep = set(corrupted_subset(n, seed))
    others = [i for i in range(n) if i not in keep]

    def edit(ref: DatasetRef, *op: str) -> list[str]:
        return ["lerobot-edit-dataset", f"--new_repo_id={ref.repo_id}", "--new_root={ROOT}", *op]

    def corrupt(src: DatasetRef, ref: DatasetRef, p: float) -> list[str]:
        return ["lerobot-contrastive-corrupt", f"--repo_id={src.repo_id}", f"--root={src.root}",
                f"--new_repo_id={ref.repo_id}", "--new_root={ROOT}", f"--p={p}", f"--seed={seed}"]  # fmt: skip

    def annotate(src: DatasetRef, ref: DatasetRef) -> list[str]:
        return ["lerobot-contrastive-annotate", f"--repo_id={src.repo_id}", f"--root={src.root}",
                f"--new_repo_id={ref.repo_id}", "--new_root={ROOT}"]  # fmt: skip

    sub, copies, flagged, mixed = refs["subset"], refs["copies"], refs["clean_flagged"], refs["mixed"]
    _make(sub, run, edit(sub, f"--repo_id={clean.repo_id}", f"--root={clean.root}",
                         "--operation.type=delete_episodes", f"--operation.episode_indices={others}"), False)  # fmt: skip
    _make(copies, run, corrupt(sub, copies, 1.0), True)
    _make(flagged, run, corrupt(clean, flagged, 0.0), True)
    merge = ["--operation.type=merge", f"--operation.repo_ids=[{flagged.repo_id},{copies.repo_id}]",
             f"--operation.roots=[{flagged.root},{copies.root}]"]  # fmt: skip
    _make(mixed, run, edit(mixed, *merge), False)
    _make(refs["clean_annotated"], run, annotate(clean, refs["clean_annotated"]), True)
    _make(refs["mixed_annotated"], run, annotate(mixed, refs["mixed_annotated"]), True)
    return refs


def label_agreement(refs: dict[str, DatasetRef]) -> dict:
    """How the consensus labels of setting (b) match the ground truth (the appended copies are the corrupted ones)."""
    n_clean = refs["clean"].num_episodes()
    n_total = refs["mixed_annotated"].num_episodes()
    bad = set(range(n_total)) - set(refs["mixed_annotated"].good_episodes)
    corrupted = set(range(n_clean, n_total))
    hits = len(bad & corrupted)
    return {"episodes": n_total, "corrupted": len(corrupted), "labelled_bad": len(bad),
            "bad_precision": hits / len(bad) if bad else None, "bad_recall": hits / len(corrupted) if corrupted else None}  # fmt: skip
