"""The setting-(c) chart: one panel per dataset grid, a bar per pooled run with its 95 % interval and a dot per
training seed, so the spread between seeds sits beside the interval over episodes."""

from __future__ import annotations

from pathlib import Path

from lerobot_contrastive_harness.experiments import pooled
from lerobot_contrastive_harness.experiments.report_c import by_run
from lerobot_contrastive_harness.experiments.setting_c import CONTRASTIVE, GRIDS, PEER_NAME


def _grid_of(key: str) -> str:
    """The grid prefix of a pooled-run key (the longest prefix that matches: c_bias_ before c_)."""
    return max((p for p in GRIDS if key.startswith(p)), key=len)


def _color(key: str, prefix: str) -> str:
    recipe = key[len(prefix) :].rsplit("_N", 1)[0]
    if key == PEER_NAME:
        return "tab:orange"
    return "tab:blue" if recipe in CONTRASTIVE else "tab:gray"


def panels(summary: dict) -> dict[str, list[tuple[str, dict]]]:
    """Grid prefix -> (pooled-run key, `pooled.pooled_run`) of each run with at least one evaluation, report order."""
    out: dict[str, list[tuple[str, dict]]] = {}
    for key, seeds in by_run(summary["rows"]).items():
        out.setdefault(_grid_of(key), []).append((key, pooled.pooled_run(seeds)))
    return {p: out[p] for p in GRIDS if p in out}


def chart(summary: dict, path: Path) -> None:
    """avg_max_reward per pooled run (bar: pooled mean, 95 % interval over every seed's episodes; dots: per-seed
    means; label: pooled pc_success), one panel per grid, the random floor dashed; written as PNG to `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grids = panels(summary)
    width = max(8.0, 0.8 * max((len(v) for v in grids.values()), default=1))
    fig, axes = plt.subplots(len(grids) or 1, 1, figsize=(width, 3.2 * max(len(grids), 1)), squeeze=False)
    floor = (summary.get("random_floor") or {}).get("avg_max_reward")
    for ax, (prefix, runs) in zip(axes[:, 0], grids.items(), strict=False):
        x = range(len(runs))
        means = [p["avg_max_reward"] for _, p in runs]
        errors = [[m - p["avg_max_reward_ci95"][0] for m, (_, p) in zip(means, runs, strict=True)],
                  [p["avg_max_reward_ci95"][1] - m for m, (_, p) in zip(means, runs, strict=True)]]  # fmt: skip
        ax.bar(x, means, yerr=errors, capsize=3, color=[_color(k, prefix) for k, _ in runs], alpha=0.8)
        for i, (_, p) in enumerate(runs):
            seeds = [v["avg_max_reward"] for v in p["per_seed"].values()]
            ax.plot([i] * len(seeds), seeds, "k.", ms=5)
            ax.text(i, 0.02, f"{p['pc_success']:.0f} %", ha="center", fontsize=7, color="white")
        if floor is not None:
            ax.axhline(floor, ls="--", color="gray", label="random policy")
            ax.legend(fontsize=7, loc="upper left")
        ax.set_xticks(list(x), [k[len(prefix) :].replace("_N", "\nN=") for k, _ in runs], fontsize=7)
        ax.set_ylim(0, 1)
        ax.set_ylabel("avg_max_reward")
        ax.set_title(GRIDS[prefix][1], fontsize=8)
    prot = summary["protocol"]
    partial = " (PARTIAL)" if summary.get("partial") else ""
    fig.suptitle(f"Push-T setting (c){partial}, role {prot['role']}, env seeds {prot['eval_seeds'][0]}.."
                 f"{prot['eval_seeds'][1]}, one-step students\nbars: pooled over training seeds "
                 f"{', '.join(map(str, summary['train_seeds']))} with 95 % CI; dots: per seed; labels: pc_success; "
                 "blue: contrastive", fontsize=8)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
