"""The setting-(c) report: per-seed and pooled tables, the claims with their targets and verdicts.

Rows are the runner's evaluation rows (`GridRunner._row` plus `base`, `train_seed`, `grid`); a pooled run is a
base name and N, e.g. `c_binary_N4` (the peer: `c_diffusion`).
"""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_contrastive_harness.experiments import pooled
from lerobot_contrastive_harness.experiments.results import interval, write_atomic, write_json
from lerobot_contrastive_harness.experiments.setting_c import GRIDS, PEER_NAME, default_n
from lerobot_contrastive_harness.experiments.variants import DECODING_N


def run_key(row: dict) -> str:
    return row["base"] if row["decoding_n"] is None else f"{row['base']}_N{row['decoding_n']}"


def by_run(rows: list[dict]) -> dict[str, dict[int, dict]]:
    """Pooled-run key -> training seed -> row (students and the peer; teachers are not pooled)."""
    out: dict[str, dict[int, dict]] = {}
    for r in rows:
        if r["policy_stage"] != "teacher":
            out.setdefault(run_key(r), {})[r["train_seed"]] = r
    return out


def claim_specs(best: str) -> list[tuple[str, str, str, float | None]]:
    """(claim, run a, run b, target) read as "a beats b by at least target" (None: the sign only): the
    numbers to reach (targets) and the comparisons beside them."""
    n, b = DECODING_N, f"c_{best}_N{default_n(best)}"
    specs = [
        (f"(c) best contrastive ({best}), default N vs good-only", b, "c_good_only_N1", 0.05),
        (f"(c) best contrastive ({best}), default N vs ambient", b, "c_ambient_N1", 0.03),
        (f"(c) best contrastive ({best}), default N vs vanilla", b, "c_vanilla_N1", 0.10),
        ("(c) guided student, N=1 vs good-only", "c_guided_N1", "c_good_only_N1", 0.03),
        (f"(c) best contrastive ({best}), N=1 vs good-only", f"c_{best}_N1", "c_good_only_N1", None),
        (f"(c) best contrastive ({best}), N=1 vs vanilla", f"c_{best}_N1", "c_vanilla_N1", None),
        (f"(c) best contrastive ({best}): decoding, default N vs N=1", f"c_{best}_N{n}", f"c_{best}_N1", None),
        ("(c) good-only vs vanilla", "c_good_only_N1", "c_vanilla_N1", None),
        ("(c) clean-data ceiling vs good-only (the most the bad demos can add)", "c_clean_ceiling_N1",
         "c_good_only_N1", None),
        (f"(c) best contrastive ({best}), default N vs the clean-data ceiling", b, "c_clean_ceiling_N1", None),
        ("(c) ambient vs good-only", "c_ambient_N1", "c_good_only_N1", None),
        ("(c) ambient vs vanilla", "c_ambient_N1", "c_vanilla_N1", None),
        ("(c) ambient + low-noise band vs ambient", "c_ambient_low_N1", "c_ambient_N1", None),
        ("(c) label conditioning alone vs vanilla", "c_labels_N1", "c_vanilla_N1", None),
        ("(c) binary vs label conditioning alone (what the contrast adds)", f"c_binary_N{n}", "c_labels_N1", None),
        ("(c) same-state noised negatives vs batch negatives (default N)", f"c_binary_noised_N{n}", f"c_binary_N{n}",
         None),
        ("(c) same-state neighbour negatives vs batch negatives (default N)", f"c_binary_neighbours_N{n}",
         f"c_binary_N{n}", None),
        ("(c) guided vs unguided binary student (N=1)", "c_guided_N1", "c_binary_N1", None),
        (f"(c) best contrastive ({best}), default N vs LeRobot diffusion, same wall clock", b, PEER_NAME, None),
        ("(c) vanilla one-step student vs LeRobot diffusion, same wall clock", "c_vanilla_N1", PEER_NAME, None),
    ]  # fmt: skip
    for prefix, name in (("c_bias_", "held-bias"), ("c_p50_", "p = 0.5")):
        specs += [(f"({name}) best contrastive ({best}), default N vs {other.replace('_', '-')}",
                   f"{prefix}{best}_N{default_n(best)}", f"{prefix}{other}_N1", 0.0)
                  for other in ("good_only", "ambient", "vanilla")]  # fmt: skip
        # The ceiling is the same for every grid: the same clean demos, before any corruption.
        specs.append((f"({name}) clean-data ceiling vs good-only (the most the bad demos can add)",
                      "c_clean_ceiling_N1", f"{prefix}good_only_N1", None))  # fmt: skip
    return specs


def claims(rows: list[dict], best: str) -> list[dict]:
    """Pooled paired differences and verdicts of every claim whose two runs share a training seed."""
    runs, out = by_run(rows), []
    for claim, a, b, target in claim_specs(best):
        if a in runs and b in runs and (d := pooled.pooled_difference(runs[a], runs[b])) is not None:
            out.append({"claim": claim, "a": a, "b": b, "target": target, **d,
                        "verdict": pooled.verdict(d["diff"], d["ci95"], target)})  # fmt: skip
    return out


def target_text(target: float | None) -> str:
    """A claim's target as the reports write it: "sign" (0), "-" (None: no target) or "+0.05"."""
    return "sign" if target == 0 else ("-" if target is None else f"+{target:.2f}")


def seed_cells(p: dict, seeds: list[int]) -> list[str]:
    """Table cells of a pooled run (`pooled.pooled_run`): "avg_max_reward (pc_success %)" per seed, "-" if absent."""
    return [f"{p['per_seed'][str(s)]['avg_max_reward']:.3f} ({p['per_seed'][str(s)]['pc_success']:.0f} %)"
            if str(s) in p["per_seed"] else "-" for s in seeds]  # fmt: skip


def header_lines(summary: dict, setting: str) -> list[str]:
    """The opening of a role grid's report (setting `setting`, e.g. "(c)"): title (with the PARTIAL marker), the
    role's seeds, the budget and statistics, the tuned values and the labels against their ground truth."""
    seeds, prot = summary["train_seeds"], summary["protocol"]
    title = f"# Push-T setting {setting}, `{summary['profile']}` profile, role `{prot['role']}`"
    if summary.get("partial"):
        title += f" (PARTIAL: {summary['progress']['done']} of {summary['progress']['total']} evaluations)"
    p = summary["profile_settings"]
    lines = [title, "",
             f"Role **{prot['role']}**: env seeds {prot['eval_seeds'][0]}..{prot['eval_seeds'][1]} "
             f"({summary['eval_episodes']} episodes per evaluation), data seed {prot['data_seed']} (the corruption "
             f"draws), training seeds {', '.join(map(str, seeds))}. "
             + ("Every value below was chosen on these seeds." if prot["role"] == "dev" else
                "No value was chosen on these seeds: the tuned values come from the dev tuning file."),
             "",
             f"Every variant: an EDM teacher of {p['teacher_steps']} steps, then a one-step student of "
             f"{p['distill_steps']} CTM steps (stock lerobot-train), batch {p['batch_size']}; stock lerobot-eval "
             "(gym-pusht `environment_state_agent_pos`). Per seed: avg_max_reward (pc_success). Pooled: the "
             "episodes of every training seed, 95 % Student t (avg_max_reward) / Wilson (pc_success) over episodes; "
             "differences: paired by env seed and training seed, pooled over the seeds both runs have, paired t.",
             "", "| tuned value | value | source |", "|---|---|---|"]  # fmt: skip
    lines += [f"| {k} | {v['value']} | {v['source']} |" for k, v in summary["tuning"].items()]
    if moved := summary.get("carried"):
        lines += ["", f"{len(moved['runs'])} of the evaluations below (teachers' included) are carried from an "
                  "earlier report (their runs are not on this machine's disk; same seeds, budget and recipe): "
                  + "; ".join(f"`{s['file']}` at commit {str(s['commit'])[:7]} ({s['machine']}, {s['date']})"
                              for s in moved["sources"]) + "."]  # fmt: skip
    for name, labels in summary.get("labels_vs_ground_truth", {}).items():
        lines += ["", f"Consensus labels of `{name}` vs its meta/corruption.json: {labels['labelled_bad']} of "
                  f"{labels['episodes']} demos labelled bad, {labels['corrupted']} corrupted; precision of 'bad' "
                  f"{_num(labels['bad_precision'])}, recall {_num(labels['bad_recall'])}."]  # fmt: skip
    return lines


def run_table(runs: dict[str, dict[int, dict]], keys: list[str], seeds: list[int]) -> list[str]:
    """Markdown table of the pooled runs `keys` of `runs` (`by_run`): per-seed cells, pooled avg_max_reward and
    pc_success with their intervals, training wall time and latency."""
    seed_head = " | ".join(f"seed {s}" for s in seeds)
    lines = [f"| run | label | {seed_head} | pooled avg_max_reward [95 % CI] | pooled pc_success % [95 % CI] | "
             "train wall / seed | latency / chunk |", "|---|---|" + "---|" * len(seeds) + "---|---|---|---|"]  # fmt: skip
    for key in keys:
        p_ = pooled.pooled_run(runs[key])
        any_row = next(iter(runs[key].values()))
        walls = [r["train_wall_s"] for r in runs[key].values()]
        latency = any_row.get("latency_ms_per_chunk")
        lines.append(f"| {key} | {any_row['label']} | {" | ".join(seed_cells(p_, seeds))} | "
                     f"{interval(p_['avg_max_reward'], p_['avg_max_reward_ci95'])} | "
                     f"{interval(p_['pc_success'], p_['pc_success_ci95'], 1)} | "
                     f"{sum(walls) / len(walls) / 60:.1f} min | "
                     f"{'-' if latency is None else f'{latency:.1f} ms'} |")  # fmt: skip
    return lines


def markdown(summary: dict) -> str:
    """The report of a setting-(c) grid (or sweep-free part of it) as markdown."""
    seeds, rows = summary["train_seeds"], summary["rows"]
    lines = header_lines(summary, "(c)")
    if summary.get("peer"):
        peer = summary["peer"]
        lines += ["", f"Peer: LeRobot `diffusion` for {peer['of']}'s {peer['budget_s'] / 60:.1f} min: "
                  f"{peer['steps']} steps ({peer['sampler']})."]  # fmt: skip
    runs = by_run(rows)
    for prefix, (dataset, title_) in GRIDS.items():
        keys = [k for k in runs if k.startswith(prefix) and not any(k.startswith(o) for o in GRIDS if o != prefix
                                                                    and o.startswith(prefix))]  # fmt: skip
        if not keys:
            continue
        lines += ["", f"## Setting (c), {title_}: `{dataset}`", "", *run_table(runs, keys, seeds)]
    found = summary["claims"]
    if found:
        lines += ["", "## Claims (a beats b): pooled paired differences and their targets", "",
                  "| claim | a | b | target | max_reward a - b [95 % CI] | per-seed mean a - b | "
                  "success a - b, points [95 % CI] | verdict |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for c in found:
            target = target_text(c["target"])
            per_seed = ", ".join(f"{s}: {d:+.3f}" for s, d in c["per_seed_diff"].items())
            lines.append(f"| {c['claim']} | {c['a']} | {c['b']} | {target} | {interval(c['diff'], c['ci95'], 3, True)}"
                         f" | {per_seed} | {interval(c['success_diff'], c['success_ci95'], 1, True)} | "
                         f"{c['verdict']} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def _num(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"


def write(summary: dict, out_dir: Path, stem: str, render=None) -> None:
    """`<stem>.json` and `<stem>.md` (`render(summary)`, default this setting's `markdown`) in `out_dir`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / f"{stem}.json", summary)
    write_atomic(out_dir / f"{stem}.md", lambda tmp: tmp.write_text((render or markdown)(summary)))


def read(path: Path) -> dict:
    return json.loads(path.read_text())
