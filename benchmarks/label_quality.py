"""Label quality and cost of consensus annotation on the 206 real Push-T demonstrations.

1. Corrupts 10 / 20 / 30 % of the episodes (``corrupt_episodes``: temporally correlated action noise,
   re-simulated) and reports, per labelling mode, precision and recall of "bad" and ROC-AUC of the
   mode's value against the ground truth.
2. Times ``annotate_dataset`` (read, score, consensus, write the new dataset and reports) on the
   imported 206 demonstrations and on 10x as many.

Run: ``.venv/bin/python benchmarks/label_quality.py`` (about 3 minutes on 2 CPU cores). Writes
``benchmarks/results/label_quality.json`` and ``benchmarks/results/label_quality.md``.
"""

import json
import tempfile
import time
from pathlib import Path

import numpy as np
from sklearn.metrics import precision_score, recall_score, roc_auc_score

from lerobot_contrastive.annotation.annotate import MODES, annotate_dataset, annotate_frames
from lerobot_contrastive.annotation.noise import corrupt_episodes
from lerobot_contrastive.data.zarr_import import read_zarr_episodes, write_pusht_dataset

REPO = Path(__file__).resolve().parents[1]
ZARR = REPO.parent / "shared" / "data" / "pusht" / "pusht_cchi_v7_replay.zarr"
OUT = REPO / "benchmarks" / "results"
FRACTIONS = (0.1, 0.2, 0.3)
NOISE_KINDS = ("ou", "bias")
SEEDS = (0, 1, 2)


def episode_frames(episodes) -> dict[str, np.ndarray]:
    """The per-frame columns ``annotate_frames`` reads, as an imported dataset holds them."""
    states = np.concatenate([ep.states for ep in episodes]).astype(np.float64)
    lengths = [len(ep.states) for ep in episodes]
    return {
        "episode_index": np.repeat(np.arange(len(episodes)), lengths),
        "simulator.state": states,
        "observation.state": states[:, :2],
    }


def label_quality(episodes) -> list[dict]:
    rows = []
    for kind in NOISE_KINDS:
        for p in FRACTIONS:
            for seed in SEEDS:
                corrupted_eps, bad = corrupt_episodes(episodes, p=p, seed=seed, kind=kind)
                frames = episode_frames(corrupted_eps)
                for mode in MODES:
                    table, _ = annotate_frames(frames, mode=mode)
                    predicted_bad = table["label"].to_numpy() == 0
                    rows.append(
                        {
                            "noise": kind,
                            "p": p,
                            "seed": seed,
                            "mode": mode,
                            "n_corrupted": int(bad.sum()),
                            "n_labelled_bad": int(predicted_bad.sum()),
                            "precision": float(precision_score(bad, predicted_bad, zero_division=0)),
                            "recall": float(recall_score(bad, predicted_bad, zero_division=0)),
                            "roc_auc": float(roc_auc_score(bad, -table["value"].to_numpy())),
                        }
                    )
                    print({k: rows[-1][k] for k in ("noise", "p", "seed", "mode", "roc_auc")})
    return rows


def timings(episodes, tmp: Path) -> list[dict]:
    rows = []
    for scale in (1, 10):
        src = tmp / f"pusht_x{scale}"
        write_pusht_dataset(list(episodes) * scale, f"bench/pusht_x{scale}", src)
        start = time.perf_counter()
        result = annotate_dataset(f"bench/pusht_x{scale}", src, f"bench/pusht_x{scale}_ann", tmp / f"ann_x{scale}")
        seconds = time.perf_counter() - start
        rows.append(
            {
                "episodes": len(result.episodes),
                "frames": int(sum(len(e.states) for e in episodes) * scale),
                "seconds": seconds,
            }
        )
        print(rows[-1])
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    """Mean over seeds per (noise, p, mode)."""
    keys = sorted({(r["noise"], r["p"], r["mode"]) for r in rows}, key=lambda k: (k[0], k[1], MODES.index(k[2])))
    out = []
    for noise, p, mode in keys:
        group = [r for r in rows if (r["noise"], r["p"], r["mode"]) == (noise, p, mode)]
        out.append(
            {"noise": noise, "p": p, "mode": mode}
            | {m: float(np.mean([r[m] for r in group])) for m in ("n_corrupted", "precision", "recall", "roc_auc")}
        )
    return out


def markdown(summary: list[dict], times: list[dict]) -> str:
    lines = [
        "# Consensus label quality on the 206 real Push-T demonstrations",
        "",
        f"Corruption: `corrupt_episodes` (defaults per kind), mean over seeds {list(SEEDS)}; labels with "
        "rule `lower_outliers`, k = 1.6, last frame. Bad = label 0; ROC-AUC of minus the mode's value.",
        "",
        "| noise | corrupted fraction | mode | corrupted (mean) | precision | recall | ROC-AUC |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        lines.append(
            f"| {r['noise']} | {r['p']:.0%} | {r['mode']} | {r['n_corrupted']:.1f} | {r['precision']:.3f} | "
            f"{r['recall']:.3f} | {r['roc_auc']:.3f} |"
        )
    lines += ["", "| annotated episodes | frames | annotate_dataset seconds |", "|---|---|---|"]
    lines += [f"| {t['episodes']} | {t['frames']} | {t['seconds']:.2f} |" for t in times]
    return "\n".join(lines) + "\n"


def main() -> None:
    episodes = read_zarr_episodes(ZARR)
    rows = label_quality(episodes)
    with tempfile.TemporaryDirectory() as tmp:
        times = timings(episodes, Path(tmp))
    summary = summarise(rows)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "label_quality.json").write_text(json.dumps({"summary": summary, "runs": rows, "timings": times}, indent=1))
    (OUT / "label_quality.md").write_text(markdown(summary, times))
    print(markdown(summary, times))


if __name__ == "__main__":
    main()
