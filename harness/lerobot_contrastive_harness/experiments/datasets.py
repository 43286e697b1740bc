"""The comparison's datasets, made with the project's and LeRobot's console scripts (each made once, resumable).

clean                the source demos (`lerobot-contrastive-import` of the zarr, or simulated episodes);
subset               a seeded third of them (`lerobot-edit-dataset delete_episodes` of the others);
copies               that third corrupted with OU action noise and re-simulated (`lerobot-contrastive-corrupt --p=1`);
clean_flagged        the clean demos with `quality.corrupted` = false (`lerobot-contrastive-corrupt --p=0`);
mixed                clean_flagged + copies (`lerobot-edit-dataset merge`): setting (b), corrupted copies APPENDED
                     after the originals, so both the clean original and its corrupted copy are in the data;
bias_copies/_mixed   the same with held-bias noise (`--kind=bias`): a second corruption recipe;
inplace_*            setting (c), the paper's: every clean demo corrupted IN PLACE with probability p
                     (`lerobot-contrastive-corrupt --p=...` of `clean`, no clean copy survives): p = 0.3 OU
                     (`inplace_ou30`, the headline), p = 0.5 OU, p = 0.3 held-bias; the ground truth is their
                     meta/corruption.json;
scarce_<kind>_k<K>   setting (d), scarce good demos: exactly K of the clean demos, drawn by the data seed, stay
                     intact and every other one is corrupted in place (`lerobot-contrastive-corrupt --keep_intact=K`
                     of `clean`), kind `ou` or `bias`, K in SCARCE_K; the ground truth (which K are intact) is their
                     meta/corruption.json (`DatasetRef.intact_episodes`, the oracle good-only arm's episodes);
*_annotated          consensus labels (`lerobot-contrastive-annotate` with the recipe's flags), read by the
                     contrastive modes and good-only; `mixed_annotated_old` pins the old label defaults.

The data seed (`Datasets.seed`) seeds the simulated source, the corrupted subset and every corruption draw.
"""

from __future__ import annotations

import json
import shutil
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CORRUPT_FRACTION = 1 / 3
# The labels before the robust thresholds (`lerobot_contrastive.annotation.annotate.OLD_DEFAULTS`):
# the paper's mu / sigma, k = 1.6, the whole trajectory for the consensus.
OLD_LABEL_FLAGS = ("--mode=score", "--rule=lower_outliers", "--statistic=mean_std", "--k=1.6", "--tail=1.0",
                   "--exclude_same_start=false")  # fmt: skip


# Scripted (simulated) demos spread their scores evenly, with no cluster of good ones: the default k = 3 labels them
# all good, which the labelled modes refuse. One scale below the center labels the worst of them bad.
SIMULATED_LABEL_FLAGS = ["--k=1"]


@dataclass(frozen=True)
class DatasetRef:
    repo_id: str
    root: Path

    @property
    def good_episodes(self) -> list[int]:
        """Consensus-good episode indices written by `lerobot-contrastive-annotate`."""
        return json.loads((self.root / "meta" / "quality" / "good_episodes.json").read_text())

    @property
    def intact_episodes(self) -> list[int]:
        """The episode indices `lerobot-contrastive-corrupt` left intact (its meta/corruption.json ground truth):
        the oracle of `good_episodes`."""
        return sorted(set(range(self.num_episodes())) - corrupted_episodes(self))

    def num_episodes(self) -> int:
        return json.loads((self.root / "meta" / "info.json").read_text())["total_episodes"]


def grid_dataset(data_dir: Path, name: str) -> DatasetRef:
    """The grid's dataset `name` under `data_dir`, finished or not: repo id `local/cmp_<name>`, root `data_dir/name`."""
    return DatasetRef(f"local/cmp_{name}", data_dir / name)


def corrupted_subset(n_episodes: int, seed: int) -> list[int]:
    """Sorted indices of the round(n / 3) episodes that get a corrupted copy (deterministic in `seed`)."""
    rng = np.random.default_rng(seed)
    size = max(1, round(n_episodes * CORRUPT_FRACTION))
    return sorted(int(i) for i in rng.choice(n_episodes, size, replace=False))


def _io(src: DatasetRef, out: DatasetRef, root: Path) -> list[str]:
    return [f"--repo_id={src.repo_id}", f"--root={src.root}", f"--new_repo_id={out.repo_id}", f"--new_root={root}"]


@dataclass(frozen=True)
class KeepSubset:
    """The episodes of `source` listed by `corrupted_subset` (the others deleted)."""

    source: str

    def inputs(self) -> tuple[str, ...]:
        return (self.source,)

    def command(self, refs: dict[str, DatasetRef], out: DatasetRef, root: Path, seed: int) -> list[str]:
        src = refs[self.source]
        n = src.num_episodes()
        keep = set(corrupted_subset(n, seed))
        others = [i for i in range(n) if i not in keep]
        return ["lerobot-edit-dataset", *_io(src, out, root), "--operation.type=delete_episodes",
                f"--operation.episode_indices={others}"]  # fmt: skip


@dataclass(frozen=True)
class Corrupt:
    """`source` with a fraction `p` of its episodes corrupted by `kind` noise and re-simulated; with `keep_intact`
    = K instead (and `p` None), every episode but K drawn by the seed."""

    source: str
    p: float | None
    kind: str = "ou"
    keep_intact: int | None = None

    def __post_init__(self) -> None:
        if (self.p is None) == (self.keep_intact is None):
            raise ValueError(f"give exactly one of p and keep_intact, got p={self.p}, keep_intact={self.keep_intact}")

    def inputs(self) -> tuple[str, ...]:
        return (self.source,)

    def command(self, refs: dict[str, DatasetRef], out: DatasetRef, root: Path, seed: int) -> list[str]:
        which = f"--p={self.p}" if self.keep_intact is None else f"--keep_intact={self.keep_intact}"
        return ["lerobot-contrastive-corrupt", *_io(refs[self.source], out, root), which, f"--kind={self.kind}",
                f"--seed={seed}"]  # fmt: skip


@dataclass(frozen=True)
class Merge:
    """The episodes of `sources`, in order."""

    sources: tuple[str, ...]

    def inputs(self) -> tuple[str, ...]:
        return self.sources

    def command(self, refs: dict[str, DatasetRef], out: DatasetRef, root: Path, seed: int) -> list[str]:
        srcs = [refs[name] for name in self.sources]
        return ["lerobot-edit-dataset", f"--new_repo_id={out.repo_id}", f"--new_root={root}", "--operation.type=merge",
                f"--operation.repo_ids=[{','.join(s.repo_id for s in srcs)}]",
                f"--operation.roots=[{','.join(str(s.root) for s in srcs)}]"]  # fmt: skip


@dataclass(frozen=True)
class Annotate:
    """Consensus labels of `source`; `flags`: lerobot-contrastive-annotate flags (empty: its defaults)."""

    source: str
    flags: tuple[str, ...] = ()

    def inputs(self) -> tuple[str, ...]:
        return (self.source,)

    def command(self, refs: dict[str, DatasetRef], out: DatasetRef, root: Path, seed: int) -> list[str]:
        return ["lerobot-contrastive-annotate", *_io(refs[self.source], out, root), *self.flags]


RECIPES = {
    "subset": KeepSubset("clean"),
    "copies": Corrupt("subset", 1.0, "ou"),
    "clean_flagged": Corrupt("clean", 0.0),
    "mixed": Merge(("clean_flagged", "copies")),
    "clean_annotated": Annotate("clean"),
    "mixed_annotated": Annotate("mixed"),
    "mixed_annotated_old": Annotate("mixed", OLD_LABEL_FLAGS),
    "bias_copies": Corrupt("subset", 1.0, "bias"),
    "bias_mixed": Merge(("clean_flagged", "bias_copies")),
    "bias_annotated": Annotate("bias_mixed"),
    "inplace_ou30": Corrupt("clean", 0.3, "ou"),
    "inplace_ou30_annotated": Annotate("inplace_ou30"),
    "inplace_ou50": Corrupt("clean", 0.5, "ou"),
    "inplace_ou50_annotated": Annotate("inplace_ou50"),
    "inplace_bias30": Corrupt("clean", 0.3, "bias"),
    "inplace_bias30_annotated": Annotate("inplace_bias30"),
}
# Setting (d): K intact demos among the corrupted others, per kind of corruption.
SCARCE_K = (10, 20, 40, 80)
SCARCE_KINDS = ("ou", "bias")


def scarce(kind: str, k: int) -> str:
    """Name of the setting-(d) dataset with `k` intact demos and the others corrupted by `kind` noise."""
    return f"scarce_{kind}_k{k}"


RECIPES.update({name: recipe for kind in SCARCE_KINDS for k in SCARCE_K for name, recipe in (
    (scarce(kind, k), Corrupt("clean", None, kind, keep_intact=k)),
    (f"{scarce(kind, k)}_annotated", Annotate(scarce(kind, k))))})  # fmt: skip
# Mixed datasets and the corrupted copies appended to them (for the ground truth of the labels).
MIXED_COPIES = {"mixed": "copies", "bias_mixed": "bias_copies"}


class Datasets:
    """Makes (or finds) the grid's datasets under `data_dir`, each on first use; safe to call from threads.

    Source: `zarr_path` (the 206 real demos) or `simulate` = (n_episodes, steps) scripted gym-pusht episodes.
    `run(cmd, log_name)` executes a command line. Every dataset is written to `<root>.partial` and renamed when
    complete, so an existing root is a finished dataset.
    """

    def __init__(self, data_dir: Path, run: Callable[[list[str], str], object], zarr_path: Path | None = None,
                 simulate: tuple[int, int] | None = None, seed: int = 0):  # fmt: skip
        self.data_dir, self.run, self.zarr_path, self.simulate, self.seed = data_dir, run, zarr_path, simulate, seed
        self.refs = {name: grid_dataset(data_dir, name) for name in ("clean", *RECIPES)}
        self._locks = {name: threading.Lock() for name in self.refs}

    def get(self, name: str) -> DatasetRef:
        """The finished dataset `name` (made now, with its inputs, if missing)."""
        if name not in self.refs:
            raise KeyError(f"unknown dataset {name!r}; known: {sorted(self.refs)}")
        recipe = RECIPES.get(name)
        for dep in recipe.inputs() if recipe else ():
            self.get(dep)
        ref = self.refs[name]
        with self._locks[name]:
            if not ref.root.exists():
                partial = ref.root.with_name(ref.root.name + ".partial")
                shutil.rmtree(partial, ignore_errors=True)
                partial.parent.mkdir(parents=True, exist_ok=True)
                if recipe is not None:
                    command = recipe.command(self.refs, ref, partial, self.seed)
                    if isinstance(recipe, Annotate) and self.simulate is not None and not recipe.flags:
                        command += SIMULATED_LABEL_FLAGS
                    self.run(command, f"data_{name}")
                else:
                    self._make_source(ref, partial)
                partial.rename(ref.root)
        return ref

    def _make_source(self, ref: DatasetRef, root: Path) -> None:
        if self.zarr_path is not None:
            self.run(["lerobot-contrastive-import", f"--zarr_path={self.zarr_path}", f"--repo_id={ref.repo_id}",
                      f"--root={root}"], "data_clean")  # fmt: skip
        elif self.simulate is not None:
            from lerobot_contrastive.data.simulated import simulate_episodes
            from lerobot_contrastive.data.zarr_import import write_pusht_dataset

            write_pusht_dataset(simulate_episodes(*self.simulate, seed=self.seed), ref.repo_id, root)
        else:
            raise ValueError(f"no {ref.root}: give a source, zarr_path or simulate")

    def made(self) -> dict[str, DatasetRef]:
        """The datasets that exist now."""
        return {name: ref for name, ref in self.refs.items() if ref.root.exists()}


def _agreement(annotated: DatasetRef, corrupted: set[int]) -> dict:
    """Precision and recall of the consensus label "bad" against the set of corrupted episode indices."""
    n_total = annotated.num_episodes()
    bad = set(range(n_total)) - set(annotated.good_episodes)
    hits = len(bad & corrupted)
    return {"episodes": n_total, "corrupted": len(corrupted), "labelled_bad": len(bad),
            "bad_precision": hits / len(bad) if bad else None, "bad_recall": hits / len(corrupted) if corrupted else None}  # fmt: skip


def label_agreement(annotated: DatasetRef, n_clean: int) -> dict:
    """How the consensus labels of a mixed dataset match the ground truth (episodes >= n_clean are the copies)."""
    return _agreement(annotated, set(range(n_clean, annotated.num_episodes())))


def corrupted_episodes(corrupted: DatasetRef) -> set[int]:
    """Indices of the episodes `lerobot-contrastive-corrupt` corrupted (its meta/corruption.json ground truth)."""
    report = json.loads((corrupted.root / "meta" / "corruption.json").read_text())
    return {e["episode_index"] for e in report["episodes"] if e["corrupted"]}


def label_agreement_in_place(annotated: DatasetRef, corrupted: DatasetRef) -> dict:
    """How the consensus labels of an in-place corrupted dataset match its ground truth (meta/corruption.json of
    the dataset that was annotated)."""
    return _agreement(annotated, corrupted_episodes(corrupted))
