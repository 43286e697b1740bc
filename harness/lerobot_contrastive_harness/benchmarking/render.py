"""Results tables of the docs, rendered from `benchmarks/results/*.json`.

Every block of README.md, docs/*.md and benchmarks/README.md written as

    <!-- results:<renderer> <json path relative to the repository root> -->
    ...
    <!-- /results -->

is rewritten with the Markdown that `RENDERERS[<renderer>]` makes from that JSON, followed by a line naming the
file, its commit, machine, date and command. `python -m lerobot_contrastive_harness.benchmarking.render` rewrites the
blocks; `--check` rewrites nothing and exits 1 naming each stale block. A renderer gets the parsed JSON, or None
where the file does not exist (the renderers of results not measured yet say so; the others raise).
"""

import argparse
import json
import re
import shlex
import sys
from collections.abc import Callable
from pathlib import Path

from lerobot_contrastive_harness.benchmarking.main_job import parse_split, runs_by_config
from lerobot_contrastive_harness.benchmarking.results import markdown_table
from lerobot_contrastive_harness.experiments import pooled, report_c, report_d
from lerobot_contrastive_harness.experiments.results import claims, interval, sign_verdict

ROOT = Path(__file__).resolve().parents[3]
DOCUMENTS = ("README.md", "docs/*.md", "benchmarks/README.md")
BLOCK = re.compile(r"(<!-- results:(?P<renderer>\S+) (?P<path>\S+) -->\n)(?P<body>.*?)(<!-- /results -->)", re.S)
NOT_MEASURED = "Not measured yet: there is no `{path}`."


def _interval(stats: dict, key: str = "avg_max_reward") -> str:
    return interval(stats[key], stats[f"{key}_ci95"])


def comparison_headline(payload: dict) -> str:
    """One row per trained variant of the grid: its one-step student at N = 1 and N = 4, its teacher, the peer."""
    variants: dict[str, dict] = {}
    for row in payload["rows"]:
        entry = variants.setdefault(row["variant"], {"label": row["label"], "group": row["group"]})
        key = row["policy_stage"] if row["policy_stage"] != "student" else f"N{row['decoding_n']}"
        entry[key] = row
    table = []
    for variant, entry in variants.items():
        first = entry.get("N1") or entry.get("peer")
        cell = f"{_interval(first)}, pc {first['pc_success']:.0f} %" if first else "-"
        decoded = entry.get("N4")
        table.append([
            f"{entry['label']} (`{variant}`)",
            cell,
            f"{_interval(decoded)}, pc {decoded['pc_success']:.0f} %" if decoded else "-",
            _interval(entry["teacher"]) if "teacher" in entry else "-",
            " / ".join(f"{r['latency_ms_per_chunk']:.1f}" for r in (first, decoded) if r and r.get("latency_ms_per_chunk")),
        ])  # fmt: skip
    headers = ["variant", "one-step student, N = 1 (peer: DDIM 10)", "N = 4 (contrastive decoding)",
               "its teacher (4 Heun steps)", "ms per chunk, N = 1 / 4"]  # fmt: skip
    partial = " **PARTIAL: the grid has not finished.**" if payload.get("partial") else ""
    seeds = payload["eval_seeds"]
    return (
        f"avg_max_reward [95 % CI] over {payload['eval_episodes']} episodes (env seeds {seeds[0]}..{seeds[1]}), "
        f"training seed {payload['train_seed']}, `{payload['profile']}` profile.{partial}\n\n"
        + markdown_table(headers, table)
    )


def comparison_claims(payload: dict) -> str:
    """The grid's paired differences (same episodes) with 95 % intervals."""
    rows = [[c["claim"], interval(c["diff"], c["ci95"], signed=True),
             sign_verdict(c["ci95"])]
            for c in claims(payload["rows"])]  # fmt: skip
    return markdown_table(["claim (a vs b)", "avg_max_reward a - b [95 % CI]", "a beats b beyond the interval"], rows)


def latency(payload: dict) -> str:
    """Median ms per chunk at batch 1 of each variant, and its ratio to the one-step N = 1 row."""
    parts = []
    for size, result in payload["results"].items():
        rows, one = result["rows"], result["rows"]["cc 1 step"]["median"]
        parts.append(
            f"U-Net {list(result['unet']['down_dims'])} (`{size}` profile), {payload['torch_threads']} torch "
            f"threads, median of {next(iter(rows.values()))['calls']} calls per variant, interleaved:\n\n"
            + markdown_table(
                ["variant", "U-Net passes", "ms per chunk", "x one step"],
                [
                    [name, r["network_passes"], f"{r['median']:.1f}", f"{r['median'] / one:.2f}"]
                    for name, r in rows.items()
                ],
            )  # fmt: skip
        )
        bound = result["roofline"]
        parts.append(
            f"\nRoofline: N = 16 with the default score ({payload.get('score_draws', 1)} noise draws) is "
            f"{bound['mflop_n16']:.0f} MFLOP against "
            f"{bound['mflop_n1']:.0f} for N = 1; at this machine's {bound['gemm_gflops']:.0f} GFLOP/s fp32 GEMM rate "
            f"no implementation gets N = 16 / N = 1 below {bound['least_ratio_n16']:.2f}.\n"
        )
    load = payload.get("load_average_at_start")
    if load:
        parts.append(f"\nLoad average (1 min) at the start {load[0]:.1f}, at the end "
                     f"{payload['load_average_at_end'][0]:.1f}.\n")  # fmt: skip
    return "".join(parts)


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.3g}"
    if isinstance(value, dict) and "median" in value:
        return f"{value['median']:.3g}"
    return str(value)


def _generic_rows(rows: dict | list) -> str:
    """Any rows (a name -> row dict or a list of rows): one column per key that holds a scalar or a median."""
    named = rows.items() if isinstance(rows, dict) else ((r.get("name", i), r) for i, r in enumerate(rows))
    named = list(named)
    keys = []
    for _, row in named:
        keys += [k for k, v in row.items() if k not in keys and k != "name" and (
            isinstance(v, int | float | str) or (isinstance(v, dict) and "median" in v))]  # fmt: skip
    return markdown_table(["row", *keys], [[name, *(_cell(row.get(k, "-")) for k in keys)] for name, row in named])


def train_throughput(payload: dict) -> str:
    """Samples per second of each training step variant (whatever rows the file has)."""
    parts = []
    for size, result in payload.get("results", {}).items():
        rows = result["rows"]
        if all("samples_per_s" in r for r in rows.values()):
            table = markdown_table(
                ["variant", "samples/s", "step s (median)", "U-Net passes per noise level", "x diffusion"],
                [[name, f"{r['samples_per_s']:.1f}", f"{r['step_s']['median']:.3f}",
                  r.get("unet_passes_per_noise_level", "-"), f"{r.get('samples_per_s_vs_diffusion', 1.0):.2f}"]
                 for name, r in rows.items()],
            )  # fmt: skip
        else:
            table = _generic_rows(rows)
        parts.append(f"U-Net {list(result['unet']['down_dims'])} (`{size}` profile), batch "
                     f"{payload.get('batch_size', '?')}, {payload['torch_threads']} torch threads:\n\n{table}")  # fmt: skip
    if "rows" in payload:  # e.g. a before/after pair of measurements
        parts.append(_generic_rows(payload["rows"]))
    return "\n".join(parts)


def main_job(payload: dict | None) -> str:
    """`bash scripts/main.sh`: its wall time, printed result and stage times."""
    if payload is None:
        return NOT_MEASURED.format(path="benchmarks/results/main_job.json") + "\n"
    result = payload["result"]
    stages = markdown_table(["stage", "minutes"], [[name.removesuffix("_s"), f"{s / 60:.1f}"]
                                                   for name, s in payload["stages"].items()])  # fmt: skip
    return (
        f"**{payload['wall_s'] / 60:.1f} min** in all; it printed avg_max_reward **{result['avg_max_reward']:.3f}**, "
        f"pc_success {result['pc_success']:.1f} % ({result['n_episodes']} episodes, N = {result['num_candidates']}"
        + (f", {result['n_action_steps']} actions per chunk" if "n_action_steps" in result else "")
        + ")."
        + (f" Skipped (their outputs existed): {', '.join(payload['skipped'])}." if payload.get("skipped") else "")
        + f"\n\n{stages}"
    )


def main_job_runs(payload: dict | None) -> str:
    """The main job's fresh-clone runs, each with its machine and seeds, and the range they span."""
    if payload is None:
        return NOT_MEASURED.format(path="benchmarks/results/main_job_runs.json") + "\n"
    rows = []
    for run in payload["runs"]:
        recipe, result = run.get("recipe", {}), run["result"]
        rows.append([run["date"][:10], run["commit"][:7], run["machine"], recipe.get("seed", "-"),
                     recipe.get("teacher_seed", "-"), f"{run['wall_s'] / 60:.1f}",
                     f"{result['avg_max_reward']:.3f}", f"{result['pc_success']:.0f} %"])  # fmt: skip
    rewards = [r["result"]["avg_max_reward"] for r in payload["runs"]]
    minutes = [r["wall_s"] / 60 for r in payload["runs"]]
    headers = ["date", "commit", "machine", "distillation seed", "teacher seed", "min in all", "avg_max_reward",
               "pc_success"]  # fmt: skip
    return (
        f"{len(rewards)} runs: avg_max_reward **{min(rewards):.3f}-{max(rewards):.3f}** (mean "
        f"{sum(rewards) / len(rewards):.3f}), {min(minutes):.1f}-{max(minutes):.1f} min in all.\n\n"
        + markdown_table(headers, rows)
    )


def test_suite_counts(payload: dict | None) -> str:
    """`bash scripts/test.sh` in one line: wall time and counts."""
    if payload is None:
        return NOT_MEASURED.format(path="benchmarks/results/test_suite.json") + "\n"
    return (f"**{payload['wall_s'] / 60:.1f} min**: {payload['passed']} passed, {payload['failed']} failed, "
            f"{payload['skipped']} skipped.\n")  # fmt: skip


def test_suite(payload: dict | None) -> str:
    """`bash scripts/test.sh`: wall time, counts and the slowest tests."""
    if payload is None:
        return test_suite_counts(payload)
    slowest = markdown_table(["slowest tests", "s"], [[f"`{t['test']}`", f"{t['s']:.0f}"] for t in payload["slowest"]])
    return f"{test_suite_counts(payload)}\n{slowest}"


def distillation(payload: dict) -> str:
    """Each CTM target's student and the teacher, paired against the baseline target."""
    rows = [[r["name"], r["network_passes"], _interval(r),
             "0" if r["difference_vs_baseline"] == 0 else interval(r["difference_vs_baseline"], r["difference_ci95"],
                                                                   signed=True)]
            for r in payload["rows"]]  # fmt: skip
    return (
        f"Teacher {payload['teacher_steps']} steps, students {payload['distill_steps']} CTM steps, "
        f"`{payload['profile']}` profile; differences paired against `{payload['baseline']}`.\n\n"
        + markdown_table(
            ["policy", "U-Net passes per chunk", "avg_max_reward [95 % CI]", "vs baseline, paired"], rows
        )  # fmt: skip
    )


def checkpoint_size(payload: dict) -> str:
    """Megabytes of a local checkpoint, a pushed export and the optimizer state per stage (gpu-profile U-Net)."""
    rows = [[stage, f"{s['checkpoint_model_MB']:.0f}", f"{s['pushed_model_MB']:.0f}", f"{s['optimizer_state_MB']:.0f}"]
            for stage, s in payload.items() if isinstance(s, dict) and "pushed_model_MB" in s]  # fmt: skip
    return markdown_table(["stage", "checkpoint model.safetensors MB", "pushed model.safetensors MB",
                           "optimizer state MB"], rows)  # fmt: skip


def student_gap(payload: dict) -> str:
    """Each grid student against its teacher sampled with the grid's and with more Heun steps, and the students
    distilled again with added flags (paired against the grid's student)."""
    steps = payload["heun_steps"]
    first = markdown_table(
        ["variant", "grid's student, N = 1", "teacher (grid's Heun steps)", f"teacher ({steps} Heun)",
         f"student / teacher ({steps} Heun)"],
        [[f"{r['label']} (`{r['variant']}`)", _interval(r["student"]), _interval(r["teacher_grid"]),
          _interval(r["teacher"]), f"{100 * r['student_vs_teacher']['ratio']:.0f} %"] for r in payload["rows"]],
    )  # fmt: skip
    again = []
    for r in payload["rows"]:
        for flags, student in (r.get("new_students") or {}).items():
            grid, teacher = student["vs_student"], student["vs_teacher"]
            again.append([f"`{r['variant']}`", f"`{flags}`", _interval(student),
                          interval(grid["diff"], grid["ci95"], signed=True), f"{100 * teacher['ratio']:.0f} %"])  # fmt: skip
    if not again:
        return first
    return (
        first
        + "\n"
        + markdown_table(
            [
                "variant",
                "distilled again with",
                "student, N = 1",
                "vs the grid's student, paired",
                f"of teacher ({steps} Heun)",
            ],
            again,
        )
    )


def contrast_reference(payload: dict) -> str:
    """DSM loss and the own (bad) chunk's f after pushing bad chunks away, per reference and bound."""
    rows = [[r["reference"], r["label_conditioning"], "DSM + push" if r["push"] else "DSM only",
             ("unbounded" if r["bound"] > 100 else f"{r['bound']:g}") if r["push"] else "-", f"{r['dsm_loss']:.2f}",
             f"{r['reward_own']:+.2f}"] for r in payload["rows"]]  # fmt: skip
    return markdown_table(["reference", "label conditioning", "loss", "reward bound", "DSM loss", "f of the bad chunk"],
                          rows)  # fmt: skip


def label_quality(payload: dict) -> str:
    """Precision, recall and ROC-AUC of "bad" against the ground truth, old and new label defaults (mode score)."""
    by = {(r["setting"], r["noise"], r["p"], r["config"]): r for r in payload["summary"] if r["mode"] == "score"}
    rows = [[setting, noise, f"{100 * p:.0f} %", f"{old['precision']:.2f} -> {new['precision']:.2f}",
             f"{old['recall']:.2f} -> {new['recall']:.2f}", f"{new['roc_auc']:.3f}"]
            for (setting, noise, p, config), new in by.items() if config == "new"
            for old in [by[(setting, noise, p, "old")]]]  # fmt: skip
    return markdown_table(["set", "noise", "corrupted", "precision old -> new", "recall old -> new",
                           "ROC-AUC of the score"], rows)  # fmt: skip


def label_quality_selection(payload: dict) -> str:
    """How the statistic and k were chosen: sets meeting both targets, worst recall and precision."""
    rows = [[r["statistic"], r["k"], f"{r['sets_meeting_targets']}/{r['sets']}", f"{r['min_recall']:.3f}",
             f"{r['min_precision']:.3f}", f"{r['heldout_mean_recall']:.3f}"] for r in payload["selection"]]  # fmt: skip
    targets = payload["targets"]
    return f"Targets: recall >= {targets['recall']}, precision >= {targets['precision']}.\n\n" + markdown_table(
        ["statistic", "k", "sets meeting both targets", "min recall", "min precision", "held-out mean recall"], rows
    )


K_SWEEP_KS = (1.0, 1.5, 1.6, 2.0, 2.5, 3.0)


def label_quality_k_sweep(payload: dict) -> str:
    """Demos kept (labelled good) against k, for the paper's upper-tail rule and the lower-outlier rule."""
    by = {(r["rule"], r["statistic"], r["k"]): r for r in payload["k_sweep"]}
    rows = []
    for rule, statistic in (("paper_upper", "mean_std"), ("paper_upper", "clipped"), ("lower_outliers", "mean_std"),
                            ("lower_outliers", "clipped")):  # fmt: skip
        cells = [by[(rule, statistic, k)] for k in K_SWEEP_KS]
        rows.append([f"`{rule}`, `{statistic}`: clean demos kept of 206", *(r["clean_kept"] for r in cells)])
        if rule == "paper_upper":  # what the rule keeps of the corrupted sets, and the corrupted share of it
            rows.append([f"`{rule}`, `{statistic}`: kept in the corrupted sets / corrupted share",
                         *(f"{r['corrupted_kept']:.1f} / {100 * r['kept_corrupted_share']:.1f} %" for r in cells)])  # fmt: skip
        else:
            rows.append([f"`{rule}`, `{statistic}`: recall of bad (corrupted sets)",
                         *(f"{r['recall']:.2f}" for r in cells)])  # fmt: skip
    return markdown_table(["rule, statistic", *(f"k = {k:g}" for k in K_SWEEP_KS)], rows)


def image_annotation(payload: dict) -> str:
    """Labels that agree with the exact pose's, and rank correlation of the labelled value, per annotate mode."""
    rows = [[f"`{mode}`", f"{r['labels_agree_reward']} / {r['episodes']}, {r['value_rank_correlation_reward']:.3f}",
             f"{r['labels_agree_fit']} / {r['episodes']}, {r['value_rank_correlation_fit']:.3f}"]
            for mode, r in payload["results"].items() if mode != "pose_fit"]  # fmt: skip
    fit = payload["results"]["pose_fit"]
    return (
        f"Fitted last-frame pose error: {fit['last_frame_position_error_px']['median']:.2f} px / "
        f"{fit['last_frame_angle_error_deg']['median']:.2f} deg (median; max "
        f"{fit['last_frame_position_error_px']['max']:.1f} px / {fit['last_frame_angle_error_deg']['max']:.1f} deg).\n\n"
        + markdown_table(["mode", "`next.reward` only", "`--pose_from_images=true`"], rows)
    )


def student_recipe(payload: dict) -> str:
    """Students of one teacher, one flag set each, paired against that teacher."""
    rows = [[r["name"], f"`{r['flags']}`", r["N"], _interval(r), f"{r['pc_success']:.0f} %",
             interval(r["vs_teacher"], r["vs_teacher_ci95"], signed=True), f"{100 * r['ratio_to_teacher']:.0f} %"]
            for r in payload["rows"]]  # fmt: skip
    return f"Teacher: {_interval(payload['teacher'])}.\n\n" + markdown_table(
        ["student", "distill flags", "N", "avg_max_reward [95 % CI]", "pc_success", "vs teacher, paired",
         "of teacher"], rows)  # fmt: skip


def split_label(split: str) -> str:
    """`1000x1140,distill:--flag` -> "1000 + 1140, distill `--flag`"."""
    teacher_steps, distill_steps, teacher_flags, distill_flags = parse_split(split)
    flags = [f", {stage} `{flag}`" for stage, stage_flags in (("teacher", teacher_flags), ("distill", distill_flags))
             for flag in stage_flags]  # fmt: skip
    return f"{teacher_steps} + {distill_steps}" + "".join(flags)


def main_job_dev(payload: dict) -> str:
    """The main job's split and decoding on dev env seeds: per config the mean over seeds, against the reference."""
    ref = payload["reference"]
    rows = []
    for c in sorted(payload["configs"], key=lambda c: -c["avg_max_reward"]):
        n, action_steps = c["decoding"].split(":")
        versus = ("0 (reference)" if "vs_reference" not in c else
                  interval(c["vs_reference"], c["vs_reference_ci95"], signed=True))  # fmt: skip
        chosen = " (chosen)" if payload["chosen"] == {"split": c["split"], "decoding": c["decoding"]} else ""
        rows.append([split_label(c["split"]) + chosen, n, action_steps,
                     ", ".join(f"{r['avg_max_reward']:.3f}" for r in payload["runs"]
                               if (r["split"], r["decoding"]) == (c["split"], c["decoding"])),
                     f"{c['avg_max_reward']:.3f}", f"{c['pc_success']:.1f} %", versus])  # fmt: skip
    low, high = payload["dev_env_seeds"]
    headers = ["teacher + distill steps (extra flags)", "N", "actions per chunk", "avg_max_reward per distill seed",
               "mean", "pc_success", "vs reference [95 % CI]"]  # fmt: skip
    return (
        f"Dev env seeds {low}..{high}; reference: {split_label(ref['split'])} steps, N:n_action_steps "
        f"{ref['decoding']}; differences pooled over the seeds both have, paired by episode.\n\n"
        + markdown_table(headers, rows)
    )


def main_job_dev_pc_success(payload: dict) -> str:
    """pc_success of each config of a `main_job_dev` file, pooled over its distillation seeds (Wilson 95 %), and
    its paired difference in points from the file's chosen config, avg_max_reward's beside it."""
    by_config = runs_by_config(payload["runs"])
    chosen = by_config[payload["chosen"]["split"], payload["chosen"]["decoding"]]
    rows = []
    for (split, decoding), by_seed in by_config.items():
        pooled_runs = pooled.pooled_run(by_seed)
        successes = sum(sum(r["successes"]) for r in by_seed.values())
        if by_seed is chosen:
            versus = ["0 (chosen)", "0 (chosen)"]
        else:
            d = pooled.pooled_difference(by_seed, chosen)
            versus = [interval(d["success_diff"], d["success_ci95"], digits=1, signed=True),
                      interval(d["diff"], d["ci95"], signed=True)]  # fmt: skip
        n, action_steps = decoding.split(":")
        rows.append((pooled_runs["pc_success"], [
            split_label(split), n, action_steps, f"{successes} / {pooled_runs['n_episodes']}",
            interval(pooled_runs["pc_success"], pooled_runs["pc_success_ci95"], digits=1), *versus]))  # fmt: skip
    headers = ["teacher + distill steps (extra flags)", "N", "actions per chunk", "successes / episodes",
               "pc_success [Wilson 95 %]", "pc_success - chosen, points [paired 95 %]",
               "avg_max_reward - chosen [paired 95 %]"]  # fmt: skip
    return markdown_table(headers, [row for _, row in sorted(rows, key=lambda r: -r[0])])


def main_job_steps(payload: dict) -> str:
    """Per main-job recipe: its training step's time and the steps it affords in the wall time of 1000 reference
    steps of its stage."""
    return markdown_table(
        ["recipe", "median step s", "p10 s", "p90 s", "steps at equal wall time"],
        [[name, f"{r['step_s']['median']:.3f}", f"{r['step_s']['p10']:.3f}", f"{r['step_s']['p90']:.3f}",
          r["steps_at_equal_wall_time"]] for name, r in payload["rows"].items()],
    )  # fmt: skip


def loader_cpu(payload: dict) -> str:
    """Per stage and loader: time per step, samples/s and the CPU of the DataLoader workers against the trainer's."""
    rows = [[name, f"{r['s_per_step']:.3f}", f"{r['samples_per_s']:.0f}", f"{r['data_s']:.3f}",
             f"{r['trainer_cpu_s'] / r['steady_steps']:.3f}", f"{r['loader_cpu_s'] / r['steady_steps']:.3f}",
             f"{100 * r['loader_share']:.0f} %"] for name, r in payload["summary"].items()]  # fmt: skip
    return f"{payload['note']}\n\n" + markdown_table(
        ["stage, loader", "s / step", "samples / s", "data_s (last log)", "trainer CPU-s / step",
         "workers' CPU-s / step", "workers / trainer CPU"], rows)  # fmt: skip


def setting_c_sweep(payload: dict | None) -> str:
    """A dev sweep of setting (c): each candidate value's one-step student on the dev seeds, and the choice."""
    if payload is None:
        return "Not measured yet: this dev sweep has not run.\n"
    rows = [[f"`{c['value']}`", c["decoding_n"],
             "-" if c["avg_max_reward"] is None else f"{c['avg_max_reward']:.3f}",
             "-" if c["pc_success"] is None else f"{c['pc_success']:.0f} %",
             "chosen" if not payload["partial"] and c["value"] == payload.get("value") else ""]
            for c in payload["candidates"]]  # fmt: skip
    seeds = payload["eval_seeds"]
    state = ("**PARTIAL: not every candidate is evaluated yet, nothing is chosen.**" if payload["partial"]
             else f"Chosen: `{payload['value']}` ({payload['rule']}).")  # fmt: skip
    return (
        f"`{payload['key']}` on dev env seeds {seeds[0]}..{seeds[1]}, data seed {payload['data_seed']}, training "
        f"seeds {', '.join(map(str, payload['train_seeds']))}. {state}\n\n"
        + markdown_table([payload["key"], "N", "avg_max_reward", "pc_success", ""], rows)
    )


def _partial(payload: dict) -> str:
    """" **PARTIAL: d of t evaluations.**" for a role report with evaluations missing, else ""."""
    progress = payload["progress"]
    return f" **PARTIAL: {progress['done']} of {progress['total']} evaluations.**" if payload["partial"] else ""


def setting_c_claims(payload: dict | None) -> str:
    """The claims of a setting-(c) grid: pooled paired differences over training seeds, targets, verdicts."""
    if payload is None:
        return "Not measured yet: the setting-(c) grid of this role has not run.\n"
    prot = payload["protocol"]
    state = _partial(payload)
    rows = [[c["claim"], report_c.target_text(c["target"]), interval(c["diff"], c["ci95"], 3, True),
             ", ".join(f"{d:+.3f}" for d in c["per_seed_diff"].values()),
             interval(c["success_diff"], c["success_ci95"], 1, True), c["verdict"]] for c in payload["claims"]]  # fmt: skip
    table = markdown_table(["claim (a vs b)", "target", "avg_max_reward a - b [95 % CI]", "per seed",
                            "pc_success a - b, points [95 % CI]", "verdict"], rows) if rows else (
        "No claim has both of its runs evaluated yet.\n")  # fmt: skip
    return (
        f"Role `{prot['role']}`: env seeds {prot['eval_seeds'][0]}..{prot['eval_seeds'][1]}, data seed "
        f"{prot['data_seed']}, training seeds {', '.join(map(str, payload['train_seeds']))}; differences paired by "
        f"episode and pooled over the training seeds.{state}\n\n" + table
    )


def _pooled_rows(payload: dict, keys: list[str]) -> list[list]:
    """Table rows of pooled runs `keys`: per-seed avg_max_reward (pc_success), pooled interval, pooled pc_success."""
    seeds, runs, rows = payload["train_seeds"], report_c.by_run(payload["rows"]), []
    for key in keys:
        p = pooled.pooled_run(runs[key])
        rows.append([f"`{key}`", next(iter(runs[key].values()))["label"], *report_c.seed_cells(p, seeds),
                     interval(p["avg_max_reward"], p["avg_max_reward_ci95"]),
                     interval(p["pc_success"], p["pc_success_ci95"], 1)])  # fmt: skip
    return rows


def _pooled_head(payload: dict) -> list[str]:
    return ["run", "recipe", *(f"seed {s}" for s in payload["train_seeds"]), "pooled avg_max_reward [95 % CI]",
            "pooled pc_success %"]  # fmt: skip


def setting_c_runs(payload: dict | None) -> str:
    """The runs of a setting-(c) grid: per training seed avg_max_reward (pc_success), pooled over seeds with 95 %
    intervals over every seed's episodes."""
    if payload is None:
        return "Not measured yet: the setting-(c) grid of this role has not run.\n"
    keys = list(report_c.by_run(payload["rows"]))
    return (f"{payload['eval_episodes']} episodes per evaluation; per seed: avg_max_reward (pc_success).\n\n"
            + markdown_table(_pooled_head(payload), _pooled_rows(payload, keys)))  # fmt: skip


def setting_c_headline(payload: dict | None) -> str:
    """The README's setting-(c) summary: the headline grid's runs and the clean-data ceiling pooled over training
    seeds, and the claims that have a target, with their verdicts."""
    if payload is None:
        return "Not measured yet: the setting-(c) test grid has not run.\n"
    prot = payload["protocol"]
    keys = [report_c.run_key(r) for r in payload["rows"] if r.get("grid") in ("headline", "ceiling") and
            r["policy_stage"] != "teacher"]  # fmt: skip
    state = _partial(payload)
    claims_ = [[c["claim"], report_c.target_text(c["target"]), interval(c["diff"], c["ci95"], 3, True),
                c["verdict"]] for c in payload["claims"] if c["target"] is not None]  # fmt: skip
    chosen = " nothing was chosen on these seeds." if prot["role"] == "test" else " the values were chosen here."
    text = (f"Role `{prot['role']}`: env seeds {prot['eval_seeds'][0]}..{prot['eval_seeds'][1]} "
            f"({payload['eval_episodes']} episodes), data seed {prot['data_seed']}, `{payload['profile']}` profile;"
            f"{chosen}{state}\n\n")  # fmt: skip
    rows = _pooled_rows(payload, list(dict.fromkeys(keys)))
    text += markdown_table(_pooled_head(payload), rows) if rows else "No headline run is evaluated yet.\n"
    if claims_:
        text += "\n" + markdown_table(["claim (a vs b), paired, pooled over seeds", "target",
                                       "avg_max_reward a - b [95 % CI]", "verdict"], claims_)  # fmt: skip
    return text


def setting_d_headline(payload: dict | None) -> str:
    """The setting-(d) summary: per kind of corruption, at the K of its largest headroom, the ceiling, good-only and
    each method at its default N pooled over training seeds with its difference to good-only and recovery R; then
    the claims at that K that carry a target and, at every other K, each method against good-only (no harm)."""
    if payload is None:
        return "Not measured yet: the setting-(d) grid of this role has not run.\n"
    prot = payload["protocol"]
    state = _partial(payload)
    text = (f"Role `{prot['role']}`: env seeds {prot['eval_seeds'][0]}..{prot['eval_seeds'][1]} "
            f"({payload['eval_episodes']} episodes), data seed {prot['data_seed']}, training seeds "
            f"{', '.join(map(str, payload['train_seeds']))}; avg_max_reward [95 % CI] (pc_success %), pooled over "
            f"the seeds, differences paired by episode.{state}\n")  # fmt: skip
    for kind, (_, title) in report_d.KINDS.items():
        best = report_d.largest_headroom(payload["headroom"], kind)
        if best is None:
            continue
        h = best["H"]
        rows = [[f"`{best['ceiling_run']}`", _cell_d(best["ceiling"]), f"H = {interval(h['diff'], h['ci95'], 3, True)}",
                 "100 %"], [f"`{best['good_only_run']}`", _cell_d(best["good_only"]), "reference", "0 %"]]  # fmt: skip
        for a in (a for a in best["arms"] if a["default_n"]):
            rec = a["recovery"]
            num = rec["vs_good_only"] if rec else None
            rows.append([f"`{a['run']}`", _cell_d(a), "-" if num is None else interval(num["diff"], num["ci95"], 3, True),
                         "-" if rec is None else report_d.format_r(rec["R"], rec["R_ci95"])])  # fmt: skip
        text += (f"\n{title}, K = {best['k']} (the largest headroom):\n\n"
                 + markdown_table(["run", "avg_max_reward (pc_success)", "run - good-only [95 % CI]", "R"], rows))  # fmt: skip
    found = [c for c in payload.get("claims", []) if c["target"] is not None
             or (not c["at_largest_headroom"] and c["vs"] == report_d.GOOD_ONLY)]  # fmt: skip
    if found:
        text += "\n" + markdown_table(
            ["kind, K", "a vs b", "target", "a - b [95 % CI]", "verdict"],
            [[f"{report_d.KINDS[c['kind']][1]}, {c['k']}", f"`{c['a']}` vs `{c['b']}`", report_c.target_text(c["target"]),
              interval(c["diff"], c["ci95"], 3, True), c["verdict"]] for c in found])  # fmt: skip
    return text


def _cell_d(p: dict | None) -> str:
    if p is None:
        return "-"
    return f"{interval(p['avg_max_reward'], p['avg_max_reward_ci95'])} ({p['pc_success']:.0f} %)"


RENDERERS: dict[str, Callable[[dict | None], str]] = {
    "comparison_headline": comparison_headline,
    "comparison_claims": comparison_claims,
    "latency": latency,
    "train_throughput": train_throughput,
    "loader_cpu": loader_cpu,
    "main_job": main_job,
    "main_job_runs": main_job_runs,
    "test_suite": test_suite,
    "test_suite_counts": test_suite_counts,
    "distillation": distillation,
    "checkpoint_size": checkpoint_size,
    "student_gap": student_gap,
    "contrast_reference": contrast_reference,
    "label_quality": label_quality,
    "label_quality_selection": label_quality_selection,
    "label_quality_k_sweep": label_quality_k_sweep,
    "image_annotation": image_annotation,
    "student_recipe": student_recipe,
    "main_job_dev": main_job_dev,
    "main_job_dev_pc_success": main_job_dev_pc_success,
    "main_job_steps": main_job_steps,
    "setting_c_sweep": setting_c_sweep,
    "setting_c_claims": setting_c_claims,
    "setting_c_runs": setting_c_runs,
    "setting_c_headline": setting_c_headline,
    "setting_d_headline": setting_d_headline,
}
# Renderers that render a "not measured yet" line where their file does not exist.
OPTIONAL = {"main_job", "main_job_runs", "test_suite", "test_suite_counts", "setting_c_sweep", "setting_c_claims",
            "setting_c_runs", "setting_c_headline", "setting_d_headline"}  # fmt: skip


def _without_note(command: str) -> str:
    """`command` without a benchmark's `--note '...'` (a free-text remark on the run, kept in the JSON only)."""
    words = shlex.split(command)
    if "--note" not in words:
        return command
    i = words.index("--note")
    return shlex.join(words[:i] + words[i + 2 :])


def provenance(payload: dict, path: str) -> str:
    """The line under every table: file, commit, machine, date, command (and a provenance note if any)."""
    commit = str(payload.get("commit", "not recorded"))
    commit = commit[:7] + ("+dirty" if commit.endswith("+dirty") else "")
    command = _without_note(str(payload.get("command", "command not recorded")))
    line = (f"<sub>From `{path}`: commit {commit}, {payload.get('machine', 'machine not recorded')}, "
            f"{str(payload.get('date', 'date not recorded'))[:10]}; `{command}`")  # fmt: skip
    note = payload.get("provenance_note")
    return line + (f" ({note})" if note else "") + ".</sub>\n"


def render_block(renderer: str, path: str, root: Path = ROOT) -> str:
    """The Markdown of one block: `renderer` applied to the JSON at `path`, then its provenance line."""
    if renderer not in RENDERERS:
        raise KeyError(f"unknown renderer {renderer!r} for {path}; known: {', '.join(RENDERERS)}")
    file = root / path
    payload = json.loads(file.read_text()) if file.exists() else None
    if payload is None and renderer not in OPTIONAL:
        raise FileNotFoundError(f"{path}: no such results file (renderer {renderer!r} needs it)")
    body = RENDERERS[renderer](payload)
    return body + ("\n" + provenance(payload, path) if payload is not None else "")


def render_text(text: str, root: Path = ROOT) -> tuple[str, list[str]]:
    """`text` with every results block rendered, and the `renderer path` of each block that changed."""
    stale = []

    def replace(match: re.Match) -> str:
        body = "\n" + render_block(match["renderer"], match["path"], root) + "\n"
        if body != match["body"]:
            stale.append(f"{match['renderer']} {match['path']}")
        return match.group(1) + body + match.group(5)

    return BLOCK.sub(replace, text), stale


def documents(root: Path = ROOT) -> list[Path]:
    return sorted({p for pattern in DOCUMENTS for p in root.glob(pattern)})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a block is stale")
    parser.add_argument("--root", type=Path, default=ROOT, help="repository root (default: this checkout)")
    args = parser.parse_args(argv)
    all_stale = []
    for doc in documents(args.root):
        text = doc.read_text()
        rendered, stale = render_text(text, args.root)
        all_stale += [f"{doc.relative_to(args.root)}: {block}" for block in stale]
        if stale and not args.check:
            doc.write_text(rendered)
    if all_stale:
        verb = "stale (run python -m lerobot_contrastive_harness.benchmarking.render)" if args.check else "rewritten"
        print("\n".join(f"{verb}: {block}" for block in all_stale))
    return 1 if args.check and all_stale else 0


if __name__ == "__main__":
    sys.exit(main())
