"""Segment labels against the corruption's per-frame ground truth, on the 206 real Push-T demos.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 .venv/bin/python benchmarks/segment_labels.py

Sets: K of the demos intact and every other one corrupted in place (`corruption.corrupt`, what
`lerobot-contrastive-corrupt --keep_intact=K --kind=KIND --window=30 --seed=1` writes), held-bias and OU noise at
their defaults, K = 20 and 40 (held-bias also K = 10, the scarce regime's chosen K), the noise in one 30-step
window per demo (the demo is good before it); and, as a check of what segments cost where the noise covers whole
demos (setting (d)'s datasets), K = 20 without a window.
Data seed 1 (the dev role's). Each set's demos are labelled three ways: as `lerobot-contrastive-annotate` labels them
(`annotate_frames` with its defaults), with its `--statistic=mixture`, and by the truth (the segment step alone);
then per frame: whole-demo labels (every frame of a bad demo bad) and segment labels (`segment_labels`, margin 0
and the default 14). Frame-level recall and precision of "bad" against
`quality.corrupted` (the noised frames and those whose re-simulated state departs by more than 5 px), and the share
of truly clean frames that stay labelled good. Also the frame ROC-AUC, noise-window frames against the intact demos'
frames, of the jerk surprise that segments use and of the alternative it replaced: the distance of a frame's next 8
actions (relative to the agent) to those of its 5 nearest intact-demo frames in agent and block pose.
Writes `benchmarks/results/segment_labels.{json,md}`; each corrupted set is cached in `outputs/segment_labels/`
(a rerun resumes, then analyses every set again: about 3 min from scratch on one core, seconds when cached).
"""

import argparse
import pickle
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from sklearn.metrics import roc_auc_score
from sklearn.neighbors import NearestNeighbors
from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.label_quality import ZARR, episode_frames  # noqa: E402
from lerobot_contrastive.annotation.annotate import annotate_frames, segment_labels  # noqa: E402
from lerobot_contrastive.annotation.corruption import corrupt  # noqa: E402
from lerobot_contrastive.annotation.segments import DEFAULT_MARGIN, action_jerk, surprise  # noqa: E402
from lerobot_contrastive.data.zarr_import import read_zarr_episodes  # noqa: E402
from lerobot_contrastive_harness.benchmarking.results import markdown_table, write_results  # noqa: E402

SEED = 1
WINDOW = 30
SETS = [("bias", 10, WINDOW), ("bias", 20, WINDOW), ("bias", 40, WINDOW), ("ou", 20, WINDOW), ("ou", 40, WINDOW), ("bias", 20, None),
        ("ou", 20, None)]  # fmt: skip
MARGINS = (0, DEFAULT_MARGIN)
LABEL_SOURCES = {"default": "annotator defaults", "mixture": "--statistic=mixture", "oracle": "truth"}
CHUNK, NEIGHBOURS = 8, 5


def frame_metrics(truth: np.ndarray, bad: np.ndarray) -> dict:
    """Recall / precision of `bad` (N,) against `truth` (N,), and the share of clean frames labelled good."""
    hits = int((truth & bad).sum())
    return {"recall": hits / max(1, int(truth.sum())), "precision": hits / max(1, int(bad.sum())),
            "clean_kept_good": float((~bad[~truth]).mean()), "labelled_bad": int(bad.sum())}  # fmt: skip


def chunk_deviation(frames: dict, intact: np.ndarray) -> np.ndarray:
    """(N,) px: distance of each frame's next CHUNK actions (relative to the agent) to the nearest of the chunks of
    its NEIGHBOURS nearest frames of other intact demos in (agent, block x, y, cos, sin angle) space."""
    state, index = frames["simulator.state"], frames["episode_index"]
    pose = np.column_stack([state[:, :4] / 512.0, 0.2 * np.cos(state[:, 4]), 0.2 * np.sin(state[:, 4])])
    ends = np.searchsorted(index, index, side="right") - 1  # last frame of each frame's episode (index is sorted)
    ahead = np.minimum(np.arange(len(index))[:, None] + np.arange(CHUNK), ends[:, None])
    chunks = (frames["action"][ahead] - state[:, None, :2]).reshape(len(index), -1)
    pool = np.flatnonzero(intact)
    longest = int(np.bincount(index).max())  # enough neighbours to hold NEIGHBOURS of other demos
    found = NearestNeighbors(n_neighbors=NEIGHBOURS + longest).fit(pose[pool]).kneighbors(pose, return_distance=False)
    out = np.empty(len(index))
    for i, rows in enumerate(pool[found]):
        others = rows[index[rows] != index[i]][:NEIGHBOURS]
        out[i] = np.linalg.norm(chunks[others] - chunks[i], axis=1).min() / np.sqrt(CHUNK)
    return out


def labelled(made, frames: dict, source: str) -> pd.DataFrame:
    """The per-episode table of the demo labels `source`: the annotator's defaults, `--statistic=mixture`, or the
    ground truth (every corrupted demo bad: the segment step alone)."""
    table, _ = annotate_frames(frames, statistic="mixture" if source == "mixture" else None)
    return table.assign(label=(~made.corrupted).astype(np.int64)) if source == "oracle" else table


def label_rows(made, frames: dict, truth: np.ndarray, source: str) -> dict:
    table = labelled(made, frames, source)
    demo_bad = table["label"].to_numpy() == 0
    out = {"demos_labelled_bad": int(demo_bad.sum()), "demo_recall": float(demo_bad[made.corrupted].mean()),
           "demo_precision": float(made.corrupted[demo_bad].mean()) if demo_bad.any() else None,
           "whole": frame_metrics(truth, demo_bad[frames["episode_index"]])}  # fmt: skip
    for margin in MARGINS:
        label, seg_table = segment_labels(frames, table, margin=margin)
        located = int(seg_table["departure_located"].sum())
        out[f"segments_m{margin}"] = frame_metrics(truth, label == 0) | {"located": located}
    return out


def run_set(made, kind: str, k: int, window: int | None) -> dict:
    frames = episode_frames(made.episodes) | {"action": np.concatenate([e.actions for e in made.episodes])}
    truth = np.concatenate(made.frames)
    result = {"kind": kind, "intact": k, "window": window, "seed": SEED, "frames": len(truth),
              "corrupted_frames": int(truth.sum()),
              "labels": {source: label_rows(made, frames, truth, source) for source in LABEL_SOURCES}}  # fmt: skip
    if window is not None:
        after = [f[w[1] :] for f, w in zip(made.frames, made.windows, strict=True) if w is not None]
        result["after_window_marked"] = float(np.concatenate(after).mean())
        intact = ~made.corrupted[frames["episode_index"]]
        in_window = np.concatenate([np.isin(np.arange(len(f)), np.arange(*w)) if w else np.zeros(len(f), bool)
                                    for f, w in zip(made.frames, made.windows, strict=True)])  # fmt: skip
        jerk = action_jerk(frames["episode_index"], frames["action"])
        signals = {"jerk_surprise": surprise(jerk, jerk[intact]), "chunk_deviation": chunk_deviation(frames, intact)}
        pick = intact | in_window
        result["window_auc"] = {name: float(roc_auc_score(in_window[pick], s[pick])) for name, s in signals.items()}
    return result


def render(rows: list[dict], seconds: float) -> str:
    def rp(m: dict) -> str:
        return f"{m['recall']:.3f} / {m['precision']:.3f}"

    head = ["kind", "K", "window", "corrupted frames", "demo labels", "demos bad (recall / precision)",
            "whole-demo R / P", "segments m0 R / P", f"segments m{DEFAULT_MARGIN} R / P",
            f"clean frames kept good (whole / segments m{DEFAULT_MARGIN})"]  # fmt: skip
    lines = []
    for r in rows:
        for source, m in r["labels"].items():
            seg = m[f"segments_m{DEFAULT_MARGIN}"]
            precision = "-" if m["demo_precision"] is None else f"{m['demo_precision']:.2f}"
            lines.append([r["kind"], r["intact"], r["window"] or "whole demo", f"{r['corrupted_frames']} / {r['frames']}",
                          LABEL_SOURCES[source], f"{m['demos_labelled_bad']} ({m['demo_recall']:.2f} / {precision})",
                          rp(m["whole"]), rp(m["segments_m0"]), f"{rp(seg)} ({seg['located']} located)",
                          f"{m['whole']['clean_kept_good']:.3f} / {seg['clean_kept_good']:.3f}"])  # fmt: skip
    auc = markdown_table(["kind", "K", "jerk surprise (segments)", "next-8-action distance to nearest intact frames",
                          "frames after the window still departed"],
                         [[r["kind"], r["intact"], f"{r['window_auc']['jerk_surprise']:.3f}",
                           f"{r['window_auc']['chunk_deviation']:.3f}", f"{r['after_window_marked']:.2f}"]
                          for r in rows if "window_auc" in r])  # fmt: skip
    return (
        f"Frame-level recall (R) and precision (P) of 'bad' against `quality.corrupted` (data seed {SEED}); "
        "'clean frames kept good': the share of uncorrupted frames labelled good; 'located': bad demos whose "
        "departure was found (the others stay bad whole). Demo labels: the annotator's defaults, "
        "`--statistic=mixture`, or the truth (the segment step alone).\n\n"
        f"{markdown_table(head, lines)}\n"
        "Frame ROC-AUC, noise-window frames against the intact demos' frames, and the share of the frames after "
        "the window whose re-simulated agent or block is still more than 5 px from the original:\n\n"
        f"{auc}\n{len(rows)} sets in {seconds:.0f} s (cached sets count only their analysis)."
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out_dir", type=Path, default=REPO / "benchmarks" / "results")
    parser.add_argument("--cache_dir", type=Path, default=REPO / "outputs" / "segment_labels")
    args = parser.parse_args(argv)
    args.cache_dir.mkdir(parents=True, exist_ok=True)
    episodes = read_zarr_episodes(ZARR, None)
    start, rows = time.perf_counter(), []
    for kind, k, window in tqdm(SETS, desc="segment label sets"):
        cache = args.cache_dir / f"{kind}_k{k}_w{window or 'all'}_s{SEED}.pkl"
        if not cache.exists():  # the corruption and re-simulation, ~45 s a set
            made = corrupt(episodes, None, SEED, kind, keep_intact=k, window=window)
            cache.write_bytes(pickle.dumps(made))
        rows.append(run_set(pickle.loads(cache.read_bytes()), kind, k, window))
    seconds = time.perf_counter() - start
    write_results(args.out_dir, "segment_labels", {"rows": rows, "seconds": round(seconds, 1)},
                  "Segment labels against the per-frame ground truth", render(rows, seconds))  # fmt: skip


if __name__ == "__main__":
    main()
