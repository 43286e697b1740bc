"""The setting-(d) chart: avg_max_reward against K (intact demos), one line per arm at its default N with its
pooled 95 % interval, the clean-data ceiling as a horizontal line (its interval shaded), one panel per kind."""

from __future__ import annotations

from pathlib import Path

from lerobot_contrastive_harness.experiments import pooled
from lerobot_contrastive_harness.experiments.report_c import by_run
from lerobot_contrastive_harness.experiments.report_d import CEILING_KEY
from lerobot_contrastive_harness.experiments.setting_d import ARMS, CEILING, CONTRASTIVE, K_VALUES, KINDS, default_n
from lerobot_contrastive_harness.experiments.setting_d import prefix as run_prefix

_STYLE = {"vanilla": ("tab:gray", "o"), "good_only": ("black", "s"), "oracle_good_only": ("tab:green", "^")}


def lines(summary: dict) -> dict[str, dict[str, list[tuple[int, dict]]]]:
    """Kind -> arm -> (K, `pooled.pooled_run`) of each evaluated K, at the arm's default N (the ceiling apart)."""
    runs, out = by_run(summary["rows"]), {}
    for kind in KINDS:
        for arm in ARMS:
            if arm == CEILING:
                continue
            points = [(k, pooled.pooled_run(runs[key])) for k in K_VALUES
                      if (key := f"{run_prefix(kind, k)}{arm}_N{default_n(arm)}") in runs]  # fmt: skip
            if points:
                out.setdefault(kind, {})[arm] = points
    return out


def chart(summary: dict, path: Path) -> None:
    """avg_max_reward against K per arm (markers: pooled mean, bars: 95 % interval over every seed's episodes;
    labels at the last K: pooled pc_success), the ceiling and the random floor as horizontal lines; PNG to `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    found = lines(summary)
    kinds = [k for k in KINDS if k in found] or [next(iter(KINDS))]
    fig, axes = plt.subplots(1, len(kinds), figsize=(6.5 * len(kinds), 4.4), squeeze=False)
    ceiling = by_run(summary["rows"]).get(CEILING_KEY)
    floor = (summary.get("random_floor") or {}).get("avg_max_reward")
    unstyled = [arm for arm in ARMS if arm not in _STYLE]
    palette = plt.get_cmap("tab20", max(len(unstyled), 1))  # one distinct colour per arm, however many
    colors = {arm: _STYLE[arm][0] if arm in _STYLE else palette(unstyled.index(arm)) for arm in ARMS}
    for ax, kind in zip(axes[0], kinds, strict=True):
        for arm, points in found.get(kind, {}).items():
            ks = [k for k, _ in points]
            means = [p["avg_max_reward"] for _, p in points]
            errors = [[m - p["avg_max_reward_ci95"][0] for m, (_, p) in zip(means, points, strict=True)],
                      [p["avg_max_reward_ci95"][1] - m for m, (_, p) in zip(means, points, strict=True)]]  # fmt: skip
            name = arm + (f" (N={default_n(arm)})" if arm in CONTRASTIVE else "")
            ax.errorbar(ks, means, yerr=errors, capsize=3, color=colors[arm], marker=_STYLE.get(arm, (0, "D"))[1],
                        ms=4, lw=1.5 if arm in CONTRASTIVE else 1.2, ls="-" if arm in CONTRASTIVE else "--",
                        label=name)  # fmt: skip
            ax.annotate(f"{points[-1][1]['pc_success']:.0f} %", (ks[-1], means[-1]), xytext=(4, 0),
                        textcoords="offset points", fontsize=6, color=colors[arm], va="center")  # fmt: skip
        if ceiling is not None:
            p = pooled.pooled_run(ceiling)
            ax.axhline(p["avg_max_reward"], color="tab:orange", lw=1.5,
                       label=f"clean ceiling (all demos uncorrupted), pc {p['pc_success']:.0f} %")  # fmt: skip
            ax.axhspan(*p["avg_max_reward_ci95"], color="tab:orange", alpha=0.15)
        if floor is not None:
            ax.axhline(floor, ls=":", color="gray", label="random policy")
        ax.set_xscale("log", base=2)
        ax.set_xticks(list(K_VALUES), [str(k) for k in K_VALUES])
        ax.set_xlabel("K: intact demos (every other demo corrupted in place)")
        ax.set_ylim(0, 1)
        ax.set_ylabel("avg_max_reward")
        ax.set_title(KINDS[kind][1], fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6, loc="lower right")
    prot = summary["protocol"]
    partial = " (PARTIAL)" if summary.get("partial") else ""
    fig.suptitle(f"Push-T setting (d), scarce good demos{partial}, role {prot['role']}, env seeds "
                 f"{prot['eval_seeds'][0]}..{prot['eval_seeds'][1]}, one-step students; pooled over training seeds "
                 f"{', '.join(map(str, summary['train_seeds']))} with 95 % CI; labels: pc_success", fontsize=8)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
