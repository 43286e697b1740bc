"""Measurements of the comparison: per-episode metrics with 95 % intervals, losses, latency, the random floor,
and the markdown table / bar chart of a results.json.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
from scipy import stats

from lerobot_contrastive_harness.experiments.variants import DECODING_N, PEER, Profile, run_name

# Logged terms kept from lerobot-train's `step:` lines: every loss, accuracy and mean implicit reward.
_LOSS_TERM = re.compile(r"loss|accuracy|reward")
# Push-T results of the paper (Diffusion / Consistency Policy code base: mean over episodes of the max coverage,
# i.e. LeRobot's avg_max_reward x 100).
PAPER_PUSHT = {"vanilla": 88.32, "contrastive": 92.46, "good-only": 85.74}


def write_atomic(path: Path, write: Callable[[Path], object]) -> None:
    """`write(tmp)` to a temporary file beside `path` (same suffix, so writers that read it, e.g. matplotlib, keep
    the format), then renamed: a reader in another thread or process sees the old file or the new one, and two
    writers never share a temporary file."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.{threading.get_ident()}.tmp{path.suffix}")
    write(tmp)
    tmp.replace(path)


def write_copies(paths: list[Path], write: Callable[[Path], object]) -> None:
    """`write` to `paths[0]` (`write_atomic`), then the same bytes copied to the other paths: a report published
    in several folders is rendered once."""
    for path in paths:
        path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(paths[0], write)
    for path in paths[1:]:
        write_atomic(path, lambda tmp: shutil.copyfile(paths[0], tmp))


def write_json(path: Path, obj) -> None:
    """Writes `obj` as JSON to `path` atomically (`write_atomic`)."""
    write_atomic(path, lambda tmp: tmp.write_text(json.dumps(obj, indent=2)))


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
            "videos": task["metrics"]["video_paths"], "max_rewards": task["metrics"]["max_rewards"],
            "successes": [bool(x) for x in task["metrics"]["successes"]]}  # fmt: skip


def paired_difference(a: list[float], b: list[float]) -> tuple[float, list[float]]:
    """Mean of a - b over the same episodes (same env seeds) and its paired Student-t 95 % interval."""
    return mean_ci95(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))


def final_losses(train_log: str) -> dict[str, float]:
    """The loss terms of the last `step:` line that lerobot-train logged (averages since the previous line)."""
    lines = [line for line in train_log.splitlines() if " step:" in line and "loss:" in line]
    if not lines:
        return {}
    found = dict(re.findall(r"\b(\w+):(-?[\d.]+(?:e[-+]?\d+)?)\b", lines[-1]))
    return {k: float(v) for k, v in found.items() if _LOSS_TERM.search(k)}


def chunk_latency_ms(checkpoint: str, num_candidates: int | None, repeats: int = 20) -> float:
    """Median wall time (ms) of one action chunk at batch 1 on CPU, one thread.

    contrastive_consistency: N candidates (generator + decoding); LeRobot diffusion (`num_candidates` None): its
    full reverse diffusion (the checkpoint's sampler and steps).
    """
    import torch

    torch.set_num_threads(1)
    # The type field of the saved config, as PreTrainedConfig.from_pretrained reads it; that would need both policy
    # types registered in this process, which imports neither until it measures.
    if json.loads((Path(checkpoint) / "config.json").read_text())["type"] == "diffusion":
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

        policy = DiffusionPolicy.from_pretrained(checkpoint)
        generate = torch.no_grad()(policy.diffusion.generate_actions)  # as its predict_action_chunk
    else:
        from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy

        policy = ContrastiveConsistencyPolicy.from_pretrained(checkpoint)
        policy.config.decoding.num_candidates = num_candidates
        generate = policy.model.generate_chunk
    policy.eval()
    cfg = policy.config
    batch = {key: torch.rand(1, cfg.n_obs_steps, *ft.shape) for key, ft in cfg.input_features.items()}
    times = []
    for i in range(repeats + 3):
        start = time.perf_counter()
        generate(batch)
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
    write_json(cache, floor)
    return floor


def best_contrastive_mode(rows: list[dict]) -> str:
    """The contrastive mode of the main grid's setting (b) with the highest avg_max_reward at its largest N
    (binary if none ran)."""
    contrastive = [r for r in rows if r["group"] == "main" and r["setting"] == "b" and r["mode"] != "off"
                   and r["policy_stage"] == "student"]  # fmt: skip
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


def reward_error_bars(rows: list[dict], key: str = "avg_max_reward") -> list[list[float]]:
    """Matplotlib error bars (below, above the mean) of each row's `key` 95 % interval (`key`_ci95)."""
    return [[r[key] - r[f"{key}_ci95"][0] for r in rows], [r[f"{key}_ci95"][1] - r[key] for r in rows]]


def _ratio(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"


def claim_specs(rows: list[dict]) -> list[tuple[str, str, str]]:
    """(claim, run a, run b) of every comparison the issue asks about; read as "a beats b"."""
    n, peer = DECODING_N, run_name(PEER.name, None)
    best_a = next((r["variant"] for r in rows if r["setting"] == "a" and r["mode"] != "off"), None)
    specs = [
        ("(b) binary, training alone (N=1) vs vanilla", "b_binary_N1", "b_vanilla_N1"),
        ("(b) binary, default decoding vs vanilla", f"b_binary_N{n}", "b_vanilla_N1"),
        ("(b) continuous, training alone (N=1) vs vanilla", "b_continuous_N1", "b_vanilla_N1"),
        ("(b) continuous, default decoding vs vanilla", f"b_continuous_N{n}", "b_vanilla_N1"),
        ("(b) good-only vs vanilla", "b_good_only_N1", "b_vanilla_N1"),
        ("(b) binary (default N) vs good-only", f"b_binary_N{n}", "b_good_only_N1"),
        ("(b) binary (default N) vs LeRobot diffusion, same wall clock", f"b_binary_N{n}", peer),
        ("(b) vanilla one-step student vs LeRobot diffusion, same wall clock", "b_vanilla_N1", peer),
        ("(b) binary: decoding, default N vs N=1", f"b_binary_N{n}", "b_binary_N1"),
        ("(b) continuous: decoding, default N vs N=1", f"b_continuous_N{n}", "b_continuous_N1"),
        ("ablation: generator's contrast vs separate MLP critic (binary, default N)", f"b_binary_N{n}",
         f"b_binary_critic_N{n}"),
        ("ablation: generator's contrast vs separate MLP critic (binary, N=1)", "b_binary_N1", "b_binary_critic_N1"),
        ("ablation: current labels vs old label defaults (binary, default N)", f"b_binary_N{n}",
         f"b_binary_old_labels_N{n}"),
        ("ablation: current labels vs old label defaults (binary, N=1)", "b_binary_N1", "b_binary_old_labels_N1"),
        ("held-bias copies: binary N=1 vs vanilla", "b_bias_binary_N1", "b_bias_vanilla_N1"),
        ("held-bias copies: binary default N vs vanilla", f"b_bias_binary_N{n}", "b_bias_vanilla_N1"),
    ]  # fmt: skip
    if best_a:
        specs += [(f"(a) {best_a}, N=1 vs vanilla", f"{best_a}_N1", "a_vanilla_N1"),
                  (f"(a) {best_a}, default decoding vs vanilla", f"{best_a}_N{n}", "a_vanilla_N1"),
                  (f"(a) {best_a}: decoding, default N vs N=1", f"{best_a}_N{n}", f"{best_a}_N1")]  # fmt: skip
    specs += [(f"{r['variant']}: one-step student (N=1) vs its teacher", run_name(r["variant"], 1), r["run"])
              for r in rows if r["policy_stage"] == "teacher"]  # fmt: skip
    return specs


def claims(rows: list[dict]) -> list[dict]:
    """Paired differences over the same episodes (same env seeds) of every claim whose two runs exist:
    max_reward (a - b) and success (percentage points), with 95 % intervals; ratio = a / b avg_max_reward."""
    by = {r["run"]: r for r in rows}
    out = []
    for claim, a, b in claim_specs(rows):
        if a in by and b in by:
            diff, ci = paired_difference(by[a]["max_rewards"], by[b]["max_rewards"])
            sdiff, sci = paired_difference(100 * np.asarray(by[a]["successes"], float),
                                           100 * np.asarray(by[b]["successes"], float))  # fmt: skip
            ratio = by[a]["avg_max_reward"] / by[b]["avg_max_reward"] if by[b]["avg_max_reward"] else None
            out.append({"claim": claim, "a": a, "b": b, "diff": diff, "ci95": ci, "success_diff": sdiff,
                        "success_ci95": sci, "ratio": ratio})  # fmt: skip
    return out


def sign_verdict(ci: list[float]) -> str:
    """Whether a beats b beyond the paired 95 % interval `ci` of a - b: "yes", or why not."""
    return "yes" if ci[0] > 0 else ("no: a is worse" if ci[1] < 0 else "no: within the interval")


_GROUPS = (("main", "b", "Setting (b): 206 demos + corrupted copies of a third of them (OU noise)"),
           ("peer", "b", "Peer: LeRobot `diffusion` on setting (b), b_vanilla's wall clock"),
           ("main", "a", "Setting (a): 206 clean demos"),
           ("ablation", "b", "Ablations (setting (b), b_binary's budget, one change each)"))  # fmt: skip


def _loss_terms(terms: dict[str, float]) -> dict[str, float]:
    """The logged terms without their total `loss`, unless the total is all there is (LeRobot's diffusion)."""
    parts = {k: v for k, v in terms.items() if k != "loss"}
    return parts or terms


def _row_line(r: dict) -> str:
    losses = "; ".join(f"{stage}: " + ", ".join(f"{k} {v:.3g}" for k, v in _loss_terms(terms).items())
                       for stage, terms in r["final_losses"].items())  # fmt: skip
    n = "-" if r["decoding_n"] is None else r["decoding_n"]
    latency = "-" if r.get("latency_ms_per_chunk") is None else f"{r['latency_ms_per_chunk']:.1f} ms"
    return (f"| {r['variant']}: {r['label']} | {r['policy_stage']} | {n} | "
            f"{interval(r['avg_max_reward'], r['avg_max_reward_ci95'], 3)} | "
            f"{interval(r['pc_success'], r['pc_success_ci95'], 1)} | {losses} | {r['train_wall_s'] / 60:.1f} min | "
            f"{latency} | {r['episodes_trained']} |")  # fmt: skip


def _paper_lines(rows: list[dict]) -> list[str]:
    by = {r["run"]: r for r in rows}
    best = max((r for r in rows if r["group"] == "main" and r["setting"] == "b" and r["mode"] != "off"
                and r["policy_stage"] == "student"), key=lambda r: r["avg_max_reward"], default=None)  # fmt: skip
    ours = {"vanilla": by.get("b_vanilla_N1"), "contrastive": best, "good-only": by.get("b_good_only_N1")}
    lines = ["", "## Beside the paper (setting (b), avg_max_reward x 100; the paper's Push-T \"success\")", "",
             "| method | paper | ours (one-step student) |", "|---|---|---|"]  # fmt: skip
    for method, paper in PAPER_PUSHT.items():
        r = ours[method]
        mine = "not run yet" if r is None else f"{100 * r['avg_max_reward']:.2f} ({r['run']})"
        lines.append(f"| {method} | {paper:.2f} | {mine} |")
    return lines


def markdown(summary: dict) -> str:
    """Every group's table, the random floor, the paper's numbers, the paired differences, as markdown."""
    p = summary["profile_settings"]
    floor, rows = summary["random_floor"], summary["rows"]
    progress = summary.get("progress", {})
    title = f"# Push-T comparison, `{summary['profile']}` profile"
    if summary.get("partial"):
        title += f" (PARTIAL: {progress.get('done', len(rows))} of {progress.get('total', '?')} evaluations)"
    flags = " ".join(f"{k}={v}" for k, v in p["policy"].items())
    distill = " ".join(f"{k}={v}" for k, v in p["distill_policy"].items())
    lines = [
        title, "",
        f"Every variant: an EDM teacher of {p['teacher_steps']} steps, then a one-step consistency student of "
        f"{p['distill_steps']} CTM steps (stock lerobot-train, `--policy.stage=teacher` then `distill`), batch "
        f"{p['batch_size']}, policy flags `{flags}`" + (f", distillation `{distill}`" if distill else "")
        + f"; training seed {summary['train_seed']} for every variant. The one-step student is evaluated (N = 1, and "
        f"the default N = {DECODING_N} of contrastive decoding for the contrastive modes). Evaluation: stock "
        f"lerobot-eval, gym-pusht `environment_state_agent_pos`, {summary['eval_episodes']} episodes with env seeds "
        f"{summary['eval_seeds'][0]}..{summary['eval_seeds'][1]} for every row. Intervals: 95 % over episodes "
        "(Student t for avg_max_reward, Wilson for pc_success; paired t for differences). Latency: one chunk at "
        "batch 1, CPU, one thread, measured next to the other training process of the pair.", "",
        f"Random-policy floor (same seeds): avg_max_reward {interval(floor['avg_max_reward'], floor['avg_max_reward_ci95'], 3)}"
        f", pc_success {floor['pc_success']:.1f} %.",
    ]  # fmt: skip
    for name, labels in summary.get("labels_vs_ground_truth", {}).items():
        lines += ["", f"Consensus labels of `{name}` vs the ground truth: {labels['labelled_bad']} of "
                  f"{labels['episodes']} demos labelled bad, {labels['corrupted']} corrupted copies; precision of "
                  f"'bad' {_ratio(labels['bad_precision'])}, recall {_ratio(labels['bad_recall'])}."]  # fmt: skip
    if "best_mode_source" in summary:
        lines += ["", f"Contrastive mode of setting (a): {summary['best_contrastive_mode']} "
                  f"({summary['best_mode_source']})."]  # fmt: skip
    peer = summary.get("peer")
    if peer:
        lines += ["", f"Peer budget: b_vanilla trained for {peer['budget_s'] / 60:.1f} min (teacher + student); "
                  f"a {peer['calibration_steps']}-step calibration run of the peer trained at "
                  f"{peer['steps_per_s']:.2f} steps/s with {peer['overhead_s']:.0f} s of start-up, so it trains "
                  f"{peer['steps']} steps" + (" (capped by the profile's peer_max_steps)" if peer.get("capped") else "") + (f" and took {peer['wall_s'] / 60:.1f} min" if "wall_s" in peer else "")
                  + f". Sampling: {peer['sampler']}."]  # fmt: skip
    lines += _paper_lines(rows)
    header = ["| variant | stage | N | avg_max_reward [95 % CI] | pc_success % [95 % CI] | final losses | train wall | "
              "latency / chunk | episodes trained |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for group, setting, title_ in _GROUPS:
        selected = [
            r for r in rows if r["group"] == group and r["setting"] == setting and r["policy_stage"] != "teacher"
        ]
        if selected:
            lines += ["", f"## {title_}", "", *header, *map(_row_line, selected)]
    teachers = [r for r in rows if r["policy_stage"] == "teacher"]
    if teachers:
        lines += ["", "## Teachers (`--eval_teacher`: the EDM teacher, Heun sampling, N = 1)", "", *header,
                  *map(_row_line, teachers)]  # fmt: skip
    found = claims(rows)
    if found:
        lines += ["", "## Paired differences (same episodes), 95 % interval", "",
                  "| claim | a | b | max_reward a - b [95 % CI] | a / b | success a - b, points [95 % CI] | "
                  "holds beyond the interval |", "|---|---|---|---|---|---|---|"]  # fmt: skip
        for c in found:
            lines.append(f"| {c['claim']} | {c['a']} | {c['b']} | {interval(c['diff'], c['ci95'], 3, True)} | "
                         f"{_ratio(c['ratio'])} | {interval(c['success_diff'], c['success_ci95'], 1, True)} | "
                         f"{sign_verdict(c['ci95'])} |")  # fmt: skip
    return "\n".join(lines) + "\n"


_COLORS = {("main", "b"): "tab:blue", ("peer", "b"): "tab:orange", ("main", "a"): "tab:green",
           ("ablation", "b"): "tab:purple"}  # fmt: skip


def bar_chart(summary: dict, path: Path) -> None:
    """avg_max_reward and pc_success per row with 95 % intervals, the random floor as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    order = {key: i for i, key in enumerate(_COLORS)}
    rows = sorted(summary["rows"], key=lambda r: (order[(r["group"], r["setting"])], r["policy_stage"] == "teacher"))
    names = [r["run"].replace("_N", "\nN=").replace("_teacher", "\nteacher") for r in rows]
    colors = ["tab:gray" if r["policy_stage"] == "teacher" else _COLORS[(r["group"], r["setting"])] for r in rows]
    fig, axes = plt.subplots(2, 1, figsize=(max(7, 0.9 * len(rows)), 7), sharex=True)
    for ax, key, ylabel, top in ((axes[0], "avg_max_reward", "avg_max_reward (95 % CI)", 1.0),
                                 (axes[1], "pc_success", "pc_success % (95 % CI)", 100.0)):  # fmt: skip
        ax.bar(range(len(rows)), [r[key] for r in rows], yerr=reward_error_bars(rows, key), capsize=3, color=colors)
        ax.axhline(summary["random_floor"][key], ls="--", color="gray", label="random policy")
        ax.set_ylabel(ylabel)
        ax.set_ylim(0, top)
    axes[1].set_xticks(range(len(rows)), names, fontsize=7)
    axes[0].legend(fontsize=8)
    partial = " (PARTIAL)" if summary.get("partial") else ""
    axes[0].set_title(f"Push-T, {summary['profile']} profile{partial}, {summary['eval_episodes']} episodes per bar, "
                      "one-step students (blue: setting b; orange: LeRobot diffusion; green: setting a; purple: "
                      "ablations; gray: teachers)", fontsize=8)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(summary: dict, out_dirs: list[Path], stem: str = "comparison") -> None:
    """`<stem>.json`, `<stem>.md` and `<stem>.png` in each of `out_dirs` (each rendered once, written whole, then
    renamed; `write_copies`)."""
    for suffix, write in ((".json", lambda p: p.write_text(json.dumps(summary, indent=2))),
                          (".md", lambda p: p.write_text(markdown(summary))),
                          (".png", lambda p: bar_chart(summary, p))):  # fmt: skip
        write_copies([d / f"{stem}{suffix}" for d in out_dirs], write)
