"""Measurements of the comparison: per-episode metrics with 95 % intervals, losses, latency, the random floor,
and the markdown table / bar chart of a results.json.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from scipy import stats

from lerobot_contrastive.experiments.variants import Profile

_LOSS_TERMS = (
    "loss",
    "dsm_loss",
    "ctm_loss",
    "critic_loss",
    "critic_accuracy",
    "generator_contrast_loss",
    "generator_contrast_accuracy",
    "reward_own",
    "reward_gap",
    "reward_good",
    "reward_bad",
)


def mean_ci95(values) -> tuple[float, list[float]]:
    """Mean and Student-t 95 % interval of the mean over episodes."""
    x = np.asarray(values, dtype=float)
    mean = float(x.mean())
    if len(x) < 2 or x.std() == 0:
        return mean, [mean, mean]
    half = float(stats.t.ppf(0.975, len(x) - 1) * stats.sem(x))
    return mean, [mean - half, mean + half]


def success_ci95(successes) -> tuple[float, list[float]]:
    """Success rate in % and its Wilson 95 % interval."""
    s = np.asarray(successes, dtype=bool)
    ci = stats.binomtest(int(s.sum()), len(s)).proportion_ci(0.95, method="wilson")
    return 100 * float(s.mean()), [100 * ci.low, 100 * ci.high]


def episode_metrics(eval_info_path: str | Path, start_seed: int) -> dict:
    """avg_max_reward and pc_success with 95 % intervals from lerobot-eval's per-episode results.

    lerobot-eval seeds episode i with start_seed + i (it does not write the seeds itself).
    """
    (task,) = json.loads(Path(eval_info_path).read_text())["per_task"]
    reward, reward_ci = mean_ci95(task["metrics"]["max_rewards"])
    success, success_ci = success_ci95(task["metrics"]["successes"])
    n = len(task["metrics"]["max_rewards"])
    return {"avg_max_reward": reward, "avg_max_reward_ci95": reward_ci, "pc_success": success,
            "pc_success_ci95": success_ci, "n_episodes": n, "seeds": [start_seed, start_seed + n - 1],
            "videos": task["metrics"]["video_paths"], "max_rewards": task["metrics"]["max_rewards"]}  # fmt: skip


def paired_difference(a: list[float], b: list[float]) -> tuple[float, list[float]]:
    """Mean of a - b over the same episodes (same env seeds) and its paired Student-t 95 % interval."""
    return mean_ci95(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))


def claims(rows: list[dict]) -> list[dict]:
    """The comparisons issue 5 asks about, as paired differences of max_reward over the same episodes."""
    by = {(r["variant"], r["decoding_n"]): r for r in rows}
    out = []

    def add(claim: str, a, b) -> None:
        if a in by and b in by:
            diff, ci = paired_difference(by[a]["max_rewards"], by[b]["max_rewards"])
            out.append({"claim": claim, "a": f"{a[0]} N={a[1]}", "b": f"{b[0]} N={b[1]}", "diff": diff, "ci95": ci})

    contrastive = sorted({r["variant"] for r in rows if r["setting"] == "b" and r["mode"] != "off"})
    n_max = max(n for _, n in by)
    for v in contrastive:
        add("(b) contrastive beats vanilla", (v, n_max), ("b_vanilla", 1))
        add("(b) contrastive training alone (N=1) vs vanilla", (v, 1), ("b_vanilla", 1))
        add("(b) decoding adds over no decoding", (v, n_max), (v, 1))
    add("(b) good-only vs vanilla", ("b_good_only", 1), ("b_vanilla", 1))
    for v in sorted({r["variant"] for r in rows if r["setting"] == "a" and r["mode"] != "off"}):
        add("(a) contrastive not worse than vanilla", (v, n_max), ("a_vanilla", 1))
        add("(a) decoding adds over no decoding", (v, n_max), (v, 1))
    return out


def final_losses(train_log: str) -> dict[str, float]:
    """The loss terms of the last `step:` line that lerobot-train logged (averages since the previous line)."""
    lines = [line for line in train_log.splitlines() if " step:" in line and "loss:" in line]
    if not lines:
        return {}
    found = dict(re.findall(r"\b(\w+):(-?[\d.]+(?:e[-+]?\d+)?)\b", lines[-1]))
    return {k: float(found[k]) for k in _LOSS_TERMS if k in found}


def chunk_latency_ms(checkpoint: str, num_candidates: int, repeats: int = 20) -> float:
    """Median wall time (ms) of one action chunk at batch 1 on CPU, one thread, N candidates (generator + decoding)."""
    import torch

    from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy

    torch.set_num_threads(1)
    policy = ContrastiveConsistencyPolicy.from_pretrained(checkpoint)
    policy.config.decoding.num_candidates = num_candidates
    policy.eval()
    cfg = policy.config
    batch = {key: torch.rand(1, cfg.n_obs_steps, *ft.shape) for key, ft in cfg.input_features.items()}
    times = []
    for i in range(repeats + 3):
        start = time.perf_counter()
        policy.generate_chunk(batch)
        if i >= 3:
            times.append(time.perf_counter() - start)
    return 1000 * float(np.median(times))


def random_floor(n_episodes: int, start_seed: int, cache: Path) -> dict:
    """avg_max_reward of uniformly random actions in gym-pusht on lerobot-eval's env seeds (start_seed + i)."""
    if cache.exists():
        return json.loads(cache.read_text())
    import gymnasium as gym
    from lerobot.envs.configs import PushtEnv

    cfg = PushtEnv(obs_type="environment_state_agent_pos")
    __import__(cfg.package_name)
    env = gym.make(cfg.gym_id, **cfg.gym_kwargs)
    max_rewards, successes = [], []
    for i in range(n_episodes):
        env.reset(seed=start_seed + i)
        env.action_space.seed(start_seed + i)
        best, success, done = 0.0, False, False
        while not done:
            _, reward, terminated, truncated, info = env.step(env.action_space.sample())
            best, success = max(best, float(reward)), success or bool(info.get("is_success", False))
            done = terminated or truncated
        max_rewards.append(best)
        successes.append(success)
    env.close()
    reward, reward_ci = mean_ci95(max_rewards)
    success, success_ci = success_ci95(successes)
    floor = {"avg_max_reward": reward, "avg_max_reward_ci95": reward_ci, "pc_success": success,
             "pc_success_ci95": success_ci, "n_episodes": n_episodes,
             "seeds": [start_seed, start_seed + n_episodes - 1]}  # fmt: skip
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(floor, indent=2))
    return floor


def best_contrastive_mode(rows: list[dict]) -> str:
    """The contrastive mode of setting (b) with the highest avg_max_reward at its largest N (binary if none ran)."""
    contrastive = [r for r in rows if r["setting"] == "b" and r["mode"] != "off"]
    if not contrastive:
        return "binary"
    top = max(contrastive, key=lambda r: (r["decoding_n"], r["avg_max_reward"]))
    return top["mode"]


def profile_dict(profile: Profile) -> dict:
    return asdict(profile)


def interval(value: float, ci: list[float], digits: int = 3, signed: bool = False) -> str:
    """`value [low, high]` with `digits` decimals; `signed` writes + on positive numbers (differences)."""
    spec = f"{'+' if signed else ''}.{digits}f"
    return f"{value:{spec}} [{ci[0]:{spec}}, {ci[1]:{spec}}]"


def reward_error_bars(rows: list[dict]) -> list[list[float]]:
    """Matplotlib error bars (below, above the mean) of each row's avg_max_reward 95 % interval."""
    return [[r["avg_max_reward"] - r["avg_max_reward_ci95"][0] for r in rows],
            [r["avg_max_reward_ci95"][1] - r["avg_max_reward"] for r in rows]]  # fmt: skip


def _ratio(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"


def markdown(summary: dict) -> str:
    """Both settings' tables, the random floor and the budget, as markdown."""
    p = summary["profile_settings"]
    floor = summary["random_floor"]
    lines = [
        f"# Push-T comparison, `{summary['profile']}` profile",
        "",
        f"Budget: {p['teacher_steps']} teacher steps" + (f" + {p['distill_steps']} distill steps" if p["distill_steps"]
        else " (teacher evaluated directly, Heun sampling)") + f", batch {p['batch_size']}, policy flags "
        f"`{' '.join(f'{k}={v}' for k, v in p['policy'].items())}`; training seed {summary['train_seed']} for every "
        f"variant. Evaluation: stock lerobot-eval, gym-pusht `environment_state_agent_pos`, "
        f"{summary['eval_episodes']} episodes with env seeds {summary['eval_seeds'][0]}..{summary['eval_seeds'][1]} "
        "for every row. Intervals: 95 % over episodes (Student t for avg_max_reward, Wilson for pc_success).",
        "",
        f"Random-policy floor (same seeds): avg_max_reward {interval(floor['avg_max_reward'], floor['avg_max_reward_ci95'], 3)}"
        f", pc_success {floor['pc_success']:.1f} %.",
    ]  # fmt: skip
    labels = summary.get("labels_vs_ground_truth")
    if labels:
        lines += ["", f"Consensus labels of setting (b) vs the ground truth: {labels['labelled_bad']} of "
                  f"{labels['episodes']} demos labelled bad, {labels['corrupted']} corrupted copies; precision of "
                  f"'bad' {_ratio(labels['bad_precision'])}, recall {_ratio(labels['bad_recall'])}."]  # fmt: skip
    if "best_mode_source" in summary:
        lines += ["", f"Contrastive mode of setting (a): {summary['best_contrastive_mode']} "
                  f"({summary['best_mode_source']})."]  # fmt: skip
    titles = {"b": "Setting (b): 206 demos + corrupted copies of a third of them",
              "a": "Setting (a): 206 clean demos"}  # fmt: skip
    for setting in ("b", "a"):
        rows = [r for r in summary["rows"] if r["setting"] == setting]
        if not rows:
            continue
        lines += ["", f"## {titles[setting]}", "",
                  "| variant | N | avg_max_reward [95 % CI] | pc_success % [95 % CI] | final losses | train wall | "
                  "latency / chunk (batch 1, CPU) | episodes trained |",
                  "|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for r in rows:
            losses = "; ".join(
                f"{stage}: " + ", ".join(f"{k} {v:.3g}" for k, v in terms.items() if k != "loss")
                for stage, terms in r["final_losses"].items()
            )
            lines.append(
                f"| {r['label']} | {r['decoding_n']} | {interval(r['avg_max_reward'], r['avg_max_reward_ci95'], 3)} | "
                f"{interval(r['pc_success'], r['pc_success_ci95'], 1)} | {losses} | {r['train_wall_s'] / 60:.1f} min | "
                f"{r['latency_ms_per_chunk']:.1f} ms | {r['episodes_trained']} |"
            )
    found = claims(summary["rows"])
    if found:
        lines += ["", "## Paired differences of max_reward (same episodes), 95 % interval", "",
                  "| claim | a | b | a - b [95 % CI] | holds beyond the interval |", "|---|---|---|---|---|"]  # fmt: skip
        for c in found:
            beyond = c["ci95"][0] > 0 if "not worse" not in c["claim"] else c["ci95"][1] > 0
            verdict = "yes" if beyond else ("no: a is worse" if c["ci95"][1] < 0 else "no: within the interval")
            lines.append(f"| {c['claim']} | {c['a']} | {c['b']} | {interval(c['diff'], c['ci95'], 3)} | {verdict} |")
    return "\n".join(lines) + "\n"


def bar_chart(summary: dict, path: Path) -> None:
    """avg_max_reward per row with 95 % intervals, both settings, the random floor as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted(summary["rows"], key=lambda r: r["setting"] != "b")
    names = [f"{r['variant']}\nN={r['decoding_n']}" for r in rows]
    means = [r["avg_max_reward"] for r in rows]
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(rows)), 4.5))
    colors = ["tab:blue" if r["setting"] == "b" else "tab:green" for r in rows]
    ax.bar(range(len(rows)), means, yerr=reward_error_bars(rows), capsize=4, color=colors)
    ax.axhline(summary["random_floor"]["avg_max_reward"], ls="--", color="gray", label="random policy")
    ax.set_xticks(range(len(rows)), names, fontsize=8)
    ax.set_ylabel("avg_max_reward (95 % CI)")
    ax.set_ylim(0, 1)
    ax.set_title(
        f"Push-T, {summary['profile']} profile, {summary['eval_episodes']} episodes per bar "
        "(blue: setting b, demos + corrupted copies; green: setting a, clean demos)",
        fontsize=9,
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(summary: dict, out_dir: Path, stem: str = "comparison") -> None:
    """`<stem>.json`, `<stem>.md` and `<stem>.png` in `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{stem}.json").write_text(json.dumps(summary, indent=2))
    (out_dir / f"{stem}.md").write_text(markdown(summary))
    bar_chart(summary, out_dir / f"{stem}.png")
