"""Label quality and cost of consensus annotation on the 206 real Push-T demonstrations.

Bad-demonstration sets (ground truth known), all from the 206 real demos:

- ``inplace``: 10 / 20 / 30 / 40 % of the demos corrupted in place (``corrupt``, OU and held-bias
  noise at their defaults, seeds 0-2);
- ``twins``: the comparison grid's setting (b): the 206 clean demos plus corrupted copies of a seeded third
  of them (``experiments.datasets.corrupted_subset``), appended, so each copy's clean twin is in the data;
- ``heldout``: recipes the defaults were not chosen on, 25 % corrupted: OU with sigma 10 px (weaker) and
  40 px (stronger), held bias of 12 px (weaker) and held for 40 steps (longer), and demos truncated at
  40-70 % of their length (a demonstrator who stops early: a kind of bad demo no noise recipe makes).

Reports, per labelling mode and for the new defaults and the old ones (``annotate.OLD_DEFAULTS``), precision
and recall of "bad" and ROC-AUC of the mode's value; the choice of statistic and k (each statistic at several
k against the targets recall >= 0.9, precision >= 0.8, ROC-AUC >= 0.97); a k sweep for both rules on the
clean and corrupted sets; the clean demos the new default labels bad, drawn at their final pose; and the
time of ``annotate_dataset`` on 206 and 2060 demos.

Run: ``PYTHONPATH=$PWD OMP_NUM_THREADS=1 .venv/bin/python benchmarks/label_quality.py`` (about 5 minutes on an
idle core; 11 min on the shared 2-core machine at a load average of 8-10). Writes
``benchmarks/results/label_quality.{json,md}``, ``label_quality_k_sweep.png`` and
``label_quality_lowest_clean.png``.
"""

import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from sklearn.metrics import roc_auc_score  # noqa: E402

from lerobot_contrastive.annotation.annotate import MODES, OLD_DEFAULTS, annotate_dataset, annotate_frames  # noqa: E402
from lerobot_contrastive.annotation.corruption import corrupt  # noqa: E402
from lerobot_contrastive.pusht import GOAL_POSE, block_keypoints  # noqa: E402
from lerobot_contrastive.annotation.scoring import (  # noqa: E402
    DEFAULT_K,
    DEFAULT_STATISTIC,
    RULES,
    STATISTICS,
    score_episodes,
    threshold,
)
from lerobot_contrastive.data.zarr_import import read_zarr_episodes, write_pusht_dataset  # noqa: E402
from lerobot_contrastive_harness.experiments.datasets import corrupted_subset  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ZARR = REPO.parent / "shared" / "data" / "pusht" / "pusht_cchi_v7_replay.zarr"
OUT = REPO / "benchmarks" / "results"
FRACTIONS = (0.1, 0.2, 0.3, 0.4)
NOISE_KINDS = ("ou", "bias")
SEEDS = (0, 1, 2)
HELDOUT_P = 0.25
HELDOUT = {
    "ou sigma 10": ("ou", {"sigma": 10.0}),
    "ou sigma 40": ("ou", {"sigma": 40.0}),
    "bias 12 px": ("bias", {"magnitude": 12.0}),
    "bias held 40": ("bias", {"duration": 40}),
    "truncated": ("truncated", {}),
}
TARGETS = {"recall": 0.9, "precision": 0.8, "roc_auc": 0.97}
SELECTION_K = (2.0, 2.5, 3.0, 3.5)
SWEEP_K = tuple(sorted({*np.round(np.arange(0.25, 4.01, 0.25), 2).tolist(), 1.6}))
TABLE_K = (0.5, 1.0, 1.5, 1.6, 2.0, 2.5, 3.0, 4.0)
NEW = {"statistic": DEFAULT_STATISTIC, "k": DEFAULT_K}
OLD = {key: OLD_DEFAULTS[key] for key in ("statistic", "k", "tail", "exclude_same_start")}


def episode_frames(episodes) -> dict[str, np.ndarray]:
    """The per-frame columns ``annotate_frames`` reads, as an imported dataset holds them."""
    states = np.concatenate([ep.states for ep in episodes]).astype(np.float64)
    lengths = [len(ep.states) for ep in episodes]
    return {
        "episode_index": np.repeat(np.arange(len(episodes)), lengths),
        "simulator.state": states,
        "observation.state": states[:, :2],
    }


def truncate_episodes(episodes, p: float, seed: int) -> tuple[list, np.ndarray]:
    """Each episode with probability p cut to a uniform 40-70 % of its frames (its start kept)."""
    rng = np.random.default_rng(seed)
    bad = rng.random(len(episodes)) < p
    return truncate(episodes, bad, rng.uniform(0.4, 0.7, len(episodes))), bad


def truncate(episodes, bad: np.ndarray, fractions: np.ndarray) -> list:
    """The episodes flagged in `bad` (E,) cut to `fractions` (E,) of their frames (at least 2, the start kept)."""
    out = []
    for ep, cut, fraction in zip(episodes, bad, fractions, strict=True):
        n = max(2, int(fraction * len(ep.states)))
        out.append(replace(ep, states=ep.states[:n], actions=ep.actions[:n], images=None) if cut else ep)
    return out


def make_sets(episodes) -> list[dict]:
    """Every bad-demonstration set: dicts with setting, noise, p, seed, frames (per-frame columns), bad (E,)."""
    sets = []
    for kind in NOISE_KINDS:
        for p in FRACTIONS:
            for seed in SEEDS:
                made = corrupt(episodes, p=p, seed=seed, kind=kind)
                eps, bad = made.episodes, made.corrupted
                sets.append({"setting": "inplace", "noise": kind, "p": p, "seed": seed, "eps": eps, "bad": bad})
        for seed in SEEDS:
            subset = corrupted_subset(len(episodes), seed)
            copies = corrupt([episodes[i] for i in subset], p=1.0, seed=seed, kind=kind).episodes
            bad = np.r_[np.zeros(len(episodes), bool), np.ones(len(copies), bool)]
            sets.append({"setting": "twins", "noise": kind, "p": len(copies) / len(bad), "seed": seed,
                         "eps": list(episodes) + copies, "bad": bad})  # fmt: skip
    for name, (kind, kwargs) in HELDOUT.items():
        for seed in SEEDS:
            if kind == "truncated":
                eps, bad = truncate_episodes(episodes, HELDOUT_P, seed)
            else:
                made = corrupt(episodes, p=HELDOUT_P, seed=seed, kind=kind, **kwargs)
                eps, bad = made.episodes, made.corrupted
            sets.append({"setting": "heldout", "noise": name, "p": HELDOUT_P, "seed": seed, "eps": eps, "bad": bad})
    for s in sets:
        s["frames"] = episode_frames(s.pop("eps"))
    return sets


def metrics(bad: np.ndarray, predicted_bad: np.ndarray, value: np.ndarray) -> dict:
    """Precision / recall of "bad" (precision 1 when nothing is labelled bad) and ROC-AUC of -value."""
    hits = int((bad & predicted_bad).sum())
    return {
        "n_corrupted": int(bad.sum()),
        "n_labelled_bad": int(predicted_bad.sum()),
        "precision": hits / predicted_bad.sum() if predicted_bad.any() else 1.0,
        "recall": hits / bad.sum() if bad.any() else 1.0,
        "roc_auc": float(roc_auc_score(bad, -value)) if 0 < bad.sum() < len(bad) else float("nan"),
    }


def label_quality(sets: list[dict]) -> list[dict]:
    """Old vs new defaults, every mode, every set."""
    rows = []
    for s in sets:
        for config, flags in (("new", NEW), ("old", OLD)):
            for mode in MODES:
                table, _ = annotate_frames(s["frames"], mode=mode, **flags)
                m = metrics(s["bad"], table["label"].to_numpy() == 0, table["value"].to_numpy())
                rows.append({k: s[k] for k in ("setting", "noise", "p", "seed")} | {"config": config, "mode": mode} | m)
        print({k: rows[-6][k] for k in ("setting", "noise", "p", "seed", "recall", "precision", "roc_auc")})
    return rows


def selection(sets: list[dict]) -> list[dict]:
    """Each statistic at each k in SELECTION_K, mode score: targets met over the in-place and twin sets."""
    scores = [(s, score_episodes(s["frames"]).score) for s in sets]
    rows = []
    for statistic in STATISTICS:
        for k in SELECTION_K:
            per_set = []
            for s, score in scores:
                good = threshold(score, k=k, statistic=statistic).good
                per_set.append({"setting": s["setting"]} | metrics(s["bad"], ~good, score))
            tuned = [r for r in per_set if r["setting"] != "heldout"]
            held = [r for r in per_set if r["setting"] == "heldout"]
            rows.append(
                {"statistic": statistic, "k": k}
                | {f"min_{m}": min(r[m] for r in tuned) for m in ("recall", "precision")}
                | {f"mean_{m}": float(np.mean([r[m] for r in tuned])) for m in ("recall", "precision")}
                | {"sets_meeting_targets": int(sum(_meets(r) for r in tuned)), "sets": len(tuned)}
                | {
                    "heldout_mean_recall": float(np.mean([r["recall"] for r in held])),
                    "heldout_mean_precision": float(np.mean([r["precision"] for r in held])),
                }  # fmt: skip
            )
    return rows


def _meets(r: dict) -> bool:
    return r["recall"] >= TARGETS["recall"] and r["precision"] >= TARGETS["precision"]


def k_sweep(clean_score: np.ndarray, sets: list[dict]) -> list[dict]:
    """Kept count on the clean demos and mean precision / recall over the in-place + twin sets, per rule,
    statistic and k (mode score). Where no demo is good (``threshold`` raises) every demo counts as bad."""
    scores = [(s["bad"], score_episodes(s["frames"]).score) for s in sets if s["setting"] != "heldout"]
    rows = []
    for rule in RULES:
        for statistic in STATISTICS:
            for k in SWEEP_K:
                clean_good = _good(clean_score, k, rule, statistic)
                runs = [(bad, score, _good(score, k, rule, statistic)) for bad, score in scores]
                m = [metrics(bad, ~good, score) for bad, score, good in runs]
                rows.append(
                    {
                        "rule": rule,
                        "statistic": statistic,
                        "k": float(k),
                        "clean_kept": int(clean_good.sum()),
                        "corrupted_kept": float(np.mean([good.sum() for _, _, good in runs])),
                        "precision": float(np.mean([x["precision"] for x in m])),
                        "recall": float(np.mean([x["recall"] for x in m])),
                        "kept_corrupted_share": float(np.mean([(b & g).sum() / max(g.sum(), 1) for b, _, g in runs])),
                    }  # fmt: skip
                )
    return rows


def _good(score: np.ndarray, k: float, rule: str, statistic: str) -> np.ndarray:
    """The good mask; all False where no demo is good (``threshold`` raises)."""
    try:
        return threshold(score, k=k, rule=rule, statistic=statistic).good
    except ValueError:
        return np.zeros(len(score), bool)


def clean_report(clean_frames: dict, episodes) -> dict:
    """The new and old default labels on the 206 clean demos, and the PNG of the lowest-scoring ones."""
    new, thr = annotate_frames(clean_frames, **NEW)
    old, old_thr = annotate_frames(clean_frames, **OLD)
    order = np.argsort(new["score"].to_numpy())
    lowest = order[:12]
    plot_lowest(new, lowest, thr.threshold, episodes)
    return {
        "new_labelled_bad": new.loc[new["label"] == 0, "episode_index"].tolist(),
        "old_labelled_bad": old.loc[old["label"] == 0, "episode_index"].tolist(),
        "new_threshold": thr.threshold, "new_center": thr.mu, "new_scale": thr.sigma,
        "old_threshold": old_thr.threshold, "old_mu": old_thr.mu, "old_sigma": old_thr.sigma,
        "lowest": [{"episode": int(i), "score": float(new["score"][i]), "coverage": float(new["coverage"][i]),
                    "alignment_deg": float(new["alignment_deg"][i]), "new_label": int(new["label"][i]),
                    "old_label": int(old["label"][i])} for i in lowest],
        "median_score": float(np.median(new["score"])),
    }  # fmt: skip


def plot_lowest(table, lowest, cut: float, episodes) -> None:
    """Final block pose (filled T) against the goal T (outline), block centre path and agent path."""
    goal = block_keypoints(GOAL_POSE)[0]
    fig, axes = plt.subplots(3, 4, figsize=(12, 9.4))
    for ax, e in zip(axes.ravel(), lowest, strict=True):
        states = episodes[e].states
        final = block_keypoints(states[-1, 2:5])[0]
        for part in (slice(0, 4), slice(4, 8)):
            ax.fill(*goal[part].T, fc="none", ec="g", lw=1.5)
            ax.fill(*final[part].T, fc="0.55", ec="k", lw=0.8, alpha=0.8)
        ax.plot(states[:, 0], states[:, 1], color="tab:blue", lw=0.6, alpha=0.6)
        ax.plot(states[:, 2], states[:, 3], color="tab:orange", lw=1.0)
        row = table.iloc[e]
        verdict = "bad" if row["label"] == 0 else "good"
        ax.set_title(
            f"demo {e}: score {row['score']:.3f} ({verdict})\ncoverage {row['coverage']:.2f}, "
            f"angle error {row['alignment_deg']:.1f} deg",
            fontsize=8.5,
            color="r" if verdict == "bad" else "k",
        )
        ax.set_xlim(0, 512)
        ax.set_ylim(512, 0)  # gym-pusht's image orientation
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        f"The 12 lowest-scoring of the 206 clean demos (new default threshold {cut:.3f}); green: goal T, "
        "grey: final block, orange: block path, blue: agent path",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(OUT / "label_quality_lowest_clean.png", dpi=90)
    plt.close(fig)


def plot_sweep(sweep: list[dict], n_clean: int) -> None:
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True)
    styles = dict(zip(STATISTICS, (("tab:red", "-"), ("tab:blue", "-"), ("tab:green", "--"), ("k", "-")), strict=True))
    for row, rule in zip(axes, RULES, strict=True):
        for statistic in STATISTICS:
            r = [x for x in sweep if x["rule"] == rule and x["statistic"] == statistic]
            k = [x["k"] for x in r]
            color, ls = styles[statistic]
            for ax, key in zip(row, ("clean_kept", "recall", "precision"), strict=True):
                ax.plot(k, [x[key] for x in r], color=color, ls=ls, label=statistic)
        row[0].set_ylabel(f"{rule}\nclean demos kept (of {n_clean})")
        row[1].set_ylabel("recall of bad (corrupted sets)")
        row[2].set_ylabel("precision of bad (corrupted sets)")
        row[1].axhline(TARGETS["recall"], color="0.6", ls=":")
        row[2].axhline(TARGETS["precision"], color="0.6", ls=":")
        for ax in row:
            ax.axvline(1.6, color="0.7", ls="--", lw=0.8)
    for ax in axes[1]:
        ax.set_xlabel("k")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("k sweep, mode score: 206 clean demos; mean over 30 in-place and twin corrupted sets (dashed: k = 1.6)")  # fmt: skip
    fig.tight_layout()
    fig.savefig(OUT / "label_quality_k_sweep.png", dpi=90)
    plt.close(fig)


def timings(episodes, tmp: Path) -> list[dict]:
    rows = []
    for scale in (1, 10):
        src = tmp / f"pusht_x{scale}"
        write_pusht_dataset(list(episodes) * scale, f"bench/pusht_x{scale}", src)
        start = time.perf_counter()
        result = annotate_dataset(f"bench/pusht_x{scale}", src, f"bench/pusht_x{scale}_ann", tmp / f"ann_x{scale}")
        seconds = time.perf_counter() - start
        rows.append({"episodes": len(result.episodes), "frames": int(sum(len(e.states) for e in episodes) * scale), "seconds": seconds})  # fmt: skip
        print(rows[-1])
    return rows


def summarise(rows: list[dict]) -> list[dict]:
    """Mean (and min of recall / precision) over seeds per (setting, noise, p, config, mode)."""
    keys = list(dict.fromkeys((r["setting"], r["noise"], r["p"], r["config"], r["mode"]) for r in rows))
    out = []
    for key in keys:
        group = [r for r in rows if (r["setting"], r["noise"], r["p"], r["config"], r["mode"]) == key]
        out.append(
            dict(zip(("setting", "noise", "p", "config", "mode"), key, strict=True))
            | {
                m: float(np.mean([r[m] for r in group]))
                for m in ("n_corrupted", "n_labelled_bad", "precision", "recall", "roc_auc")
            }  # fmt: skip
            | {"min_recall": min(r["recall"] for r in group), "min_precision": min(r["precision"] for r in group)}
        )
    return out


def markdown(summary, select, sweep, clean, times, seconds) -> str:
    new_flags = f"`--statistic={NEW['statistic']} --k={NEW['k']}` (defaults)"
    old_flags = "`" + " ".join(f"--{k}={str(v).lower()}" for k, v in OLD.items()) + "`"
    lines = [
        "# Consensus label quality on the 206 real Push-T demonstrations",
        "",
        f"`PYTHONPATH=$PWD OMP_NUM_THREADS=1 .venv/bin/python benchmarks/label_quality.py` ({seconds / 60:.1f} min, one core). "  # fmt: skip
        f"Means over seeds {list(SEEDS)}; bad = label 0; ROC-AUC of minus the mode's value; rule `lower_outliers`, last frame. "
        f"Targets: recall >= {TARGETS['recall']}, precision >= {TARGETS['precision']}, ROC-AUC >= {TARGETS['roc_auc']} "
        "(**bold**: missed). Sets: `inplace` = a fraction of the demos corrupted in place; `twins` = the 206 clean demos "
        "+ corrupted copies of a seeded third (grid setting (b)); `heldout` = recipes not used to choose the defaults, 25 % bad.",
        "",
        f"- new: {new_flags}, `--tail=1/3`, same-start neighbours excluded",
        f"- old: {old_flags}",
        "",
        "## Choice of statistic and k (mode score, 30 in-place and twin sets)",
        "",
        "| statistic | k | sets meeting recall and precision targets | min recall | min precision | mean recall | mean precision | held-out mean recall | held-out mean precision |",  # fmt: skip
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in select:
        lines.append(
            f"| {r['statistic']} | {r['k']} | {r['sets_meeting_targets']}/{r['sets']} | {r['min_recall']:.3f} | "
            f"{r['min_precision']:.3f} | {r['mean_recall']:.3f} | {r['mean_precision']:.3f} | "
            f"{r['heldout_mean_recall']:.3f} | {r['heldout_mean_precision']:.3f} |"
        )
    lines += [
        "",
        "## Old and new defaults per set (mean over seeds)",
        "",
        "| set | noise | corrupted | mode | precision new | recall new | ROC-AUC new | precision old | recall old | ROC-AUC old |",  # fmt: skip
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        if r["config"] != "new":
            continue
        o = next(x for x in summary if x["config"] == "old" and all(x[k] == r[k] for k in ("setting", "noise", "p", "mode")))  # fmt: skip
        p = f"{r['p']:.0%}" if r["setting"] != "twins" else f"{r['n_corrupted']:.0f} copies"
        cells = [_cell(r, m) for m in ("precision", "recall", "roc_auc")] + [_cell(o, m) for m in ("precision", "recall", "roc_auc")]  # fmt: skip
        lines.append(f"| {r['setting']} | {r['noise']} | {p} | {r['mode']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## The 206 clean demos",
        "",
        f"New default: {len(clean['new_labelled_bad'])} labelled bad {clean['new_labelled_bad']} (center "
        f"{clean['new_center']:.4f}, scale {clean['new_scale']:.4f}, threshold {clean['new_threshold']:.4f}); old: "
        f"{len(clean['old_labelled_bad'])} labelled bad (mu {clean['old_mu']:.4f}, sigma {clean['old_sigma']:.4f}, "
        f"threshold {clean['old_threshold']:.4f}). Median score {clean['median_score']:.4f}. Lowest-scoring demos "
        "([plot](label_quality_lowest_clean.png)):",
        "",
        "| demo | score | coverage | angle error (deg) | new label | old label |",
        "|---|---|---|---|---|---|",
    ]
    lines += [f"| {r['episode']} | {r['score']:.3f} | {r['coverage']:.3f} | {r['alignment_deg']:.1f} | {r['new_label']} | {r['old_label']} |" for r in clean["lowest"]]  # fmt: skip
    lines += [
        "",
        "## k sweep (mode score; [plot](label_quality_k_sweep.png))",
        "",
        "Clean kept: of the 206 clean demos; corrupted: mean over the 30 in-place and twin sets; kept corrupted "
        "share: fraction of the kept (good) demos that are corrupted. Clean kept 0: no demo is good.",
        "",
        "| rule | statistic | k | clean kept | corrupted sets: kept | precision | recall | kept corrupted share |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in sweep:
        if r["k"] in TABLE_K:
            lines.append(
                f"| {r['rule']} | {r['statistic']} | {r['k']} | {r['clean_kept']} | {r['corrupted_kept']:.1f} | "
                f"{r['precision']:.3f} | {r['recall']:.3f} | {r['kept_corrupted_share']:.3f} |"
            )
    lines += ["", "## Cost", "", "| annotated episodes | frames | annotate_dataset seconds |", "|---|---|---|"]
    lines += [f"| {t['episodes']} | {t['frames']} | {t['seconds']:.2f} |" for t in times]
    return "\n".join(lines) + "\n"


def _cell(r: dict, m: str) -> str:
    text = f"{r[m]:.3f}"
    return text if r[m] >= TARGETS[m] else f"**{text}**"


def main() -> None:
    start = time.perf_counter()
    episodes = read_zarr_episodes(ZARR)
    clean_frames = episode_frames(episodes)
    sets = make_sets(episodes)
    print(f"{len(sets)} sets in {time.perf_counter() - start:.0f} s")
    rows = label_quality(sets)
    select = selection(sets)
    sweep = k_sweep(score_episodes(clean_frames).score, sets)
    plot_sweep(sweep, len(episodes))
    clean = clean_report(clean_frames, episodes)
    with tempfile.TemporaryDirectory() as tmp:
        times = timings(episodes, Path(tmp))
    summary = summarise(rows)
    seconds = time.perf_counter() - start
    OUT.mkdir(parents=True, exist_ok=True)
    result = {"new": NEW, "old": OLD, "targets": TARGETS, "summary": summary, "selection": select, "k_sweep": sweep,
              "clean": clean, "runs": rows, "timings": times, "seconds": seconds}  # fmt: skip
    (OUT / "label_quality.json").write_text(json.dumps(result, indent=1, default=lambda x: x.item()))
    text = markdown(summary, select, sweep, clean, times, seconds)
    (OUT / "label_quality.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
