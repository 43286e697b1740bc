"""The setting-(d) report: per kind of corruption and K, the headroom H(K) = ceiling - good-only and each arm's
recovery R = (arm - good-only) / H, beside per-seed and pooled tables of every run.

Rows are the runner's evaluation rows (as setting (c)'s, `report_c.by_run`); a pooled run is a base name and N,
e.g. `d_k20_binary_N4`, the ceiling `d_clean_ceiling_N1` (one run for every K). Every difference is paired by env
seed and training seed and pooled over the seeds both runs have (`pooled.pooled_difference`); R divides the
pooled difference arm - good-only by the headroom over the same seeds, and its interval is the numerator's paired
interval divided by that headroom (the headroom's own uncertainty is its interval, reported beside it). R is
undefined (None) where the headroom is not positive.
"""

from __future__ import annotations

from pathlib import Path

from lerobot_contrastive_harness.experiments import pooled, report_c
from lerobot_contrastive_harness.experiments.report_c import by_run
from lerobot_contrastive_harness.experiments.results import interval
from lerobot_contrastive_harness.experiments.setting_d import (
    ARMS,
    CEILING,
    CEILING_NAME,
    GOOD_ONLY,
    K_VALUES,
    KINDS,
    METHODS,
    arm_of,
    default_n,
    prefix,
)
from lerobot_contrastive_harness.experiments.variants import DECODING_N

CEILING_KEY = f"{CEILING_NAME}_N1"
# The numbers to reach at the K of the largest headroom of the headline kind: R >= RECOVERY_TARGET of H over
# good-only, and BEYOND_AMBIENT over ambient, each with the paired interval above 0; the other kinds at their
# largest headroom: the same signs; elsewhere (other K) only the sign is read.
HEADLINE_KIND = "ou"
RECOVERY_TARGET = 0.5
BEYOND_AMBIENT = 0.03


def _pooled(by_seed: dict[int, dict]) -> dict:
    p = pooled.pooled_run(by_seed)
    return {k: p[k] for k in ("avg_max_reward", "avg_max_reward_ci95", "pc_success", "pc_success_ci95",
                              "train_seeds", "n_episodes")}  # fmt: skip


def _ratio(num: float, den: float) -> float | None:
    return num / den if den > 0 else None


def recovery(arm: dict[int, dict], good: dict[int, dict], ceiling: dict[int, dict]) -> dict | None:
    """arm - good-only paired over the seeds all three runs share, the headroom over the same seeds, and R (on
    avg_max_reward and on pc_success) with the numerator's interval divided by that headroom; None without a
    shared seed. R on pc_success is None unless its headroom is above 0 beyond its interval (a ratio over a
    headroom of a point or two of successes says nothing)."""
    seeds = set(arm) & set(good) & set(ceiling)
    if not seeds:
        return None
    num = pooled.pooled_difference({s: arm[s] for s in seeds}, {s: good[s] for s in seeds})
    h = pooled.pooled_difference({s: ceiling[s] for s in seeds}, {s: good[s] for s in seeds})
    r = _ratio(num["diff"], h["diff"])
    return {"vs_good_only": num, "headroom": h["diff"], "headroom_success": h["success_diff"], "R": r,
            "R_ci95": None if r is None else [num["ci95"][0] / h["diff"], num["ci95"][1] / h["diff"]],
            "R_success": _ratio(num["success_diff"], h["success_diff"]) if h["success_ci95"][0] > 0 else None}  # fmt: skip


def headroom(rows: list[dict], ks: tuple[int, ...] = K_VALUES, kinds: tuple[str, ...] = tuple(KINDS)) -> list[dict]:
    """Per kind and K with an evaluated good-only: the ceiling, good-only, H(K) = ceiling - good-only (pooled
    paired difference, None until the ceiling is evaluated) and, for each other evaluated arm and N, its pooled
    value and `recovery`."""
    runs, out = by_run(rows), []
    ceiling = runs.get(CEILING_KEY)
    for kind in kinds:
        for k in ks:
            p = prefix(kind, k)
            good = runs.get(f"{p}{GOOD_ONLY}_N1")
            if good is None:
                continue
            arms = []
            for arm in ARMS:
                if arm in (GOOD_ONLY, CEILING):
                    continue
                for n in dict.fromkeys((default_n(arm), 1, DECODING_N)):
                    if (got := runs.get(f"{p}{arm}_N{n}")) is not None:
                        arms.append({"arm": arm, "decoding_n": n, "default_n": n == default_n(arm),
                                     "run": f"{p}{arm}_N{n}", **_pooled(got),
                                     "recovery": recovery(got, good, ceiling) if ceiling else None})  # fmt: skip
            out.append({"kind": kind, "k": k, "good_only_run": f"{p}{GOOD_ONLY}_N1", "good_only": _pooled(good),
                        "ceiling_run": CEILING_KEY, "ceiling": _pooled(ceiling) if ceiling else None,
                        "H": pooled.pooled_difference(ceiling, good) if ceiling else None, "arms": arms})  # fmt: skip
    return out


def largest_headroom(entries: list[dict], kind: str) -> dict | None:
    """The entry of `kind` with the largest H (None while no H is measured)."""
    found = [e for e in entries if e["kind"] == kind and e["H"] is not None]
    return max(found, key=lambda e: e["H"]["diff"]) if found else None


def claims(rows: list[dict], entries: list[dict]) -> list[dict]:
    """Each method arm at its default N against good-only, ambient and vanilla of its kind and K (pooled paired
    differences, `pooled.verdict`). At the K of the kind's largest headroom (`largest_headroom`: on the dev role the
    K to claim at, on the test role the K it ran) the targets of HEADLINE_KIND are R >= RECOVERY_TARGET (a difference
    of RECOVERY_TARGET x H over good-only) and +BEYOND_AMBIENT over ambient, and those of the other kinds the same
    signs (target 0); at every other K only the sign is read (no harm where good demos are plentiful)."""
    runs, out = by_run(rows), []
    for kind in KINDS:
        chosen = largest_headroom(entries, kind)
        for e in (e for e in entries if e["kind"] == kind):
            p, at_chosen = prefix(kind, e["k"]), e is chosen
            targets: dict[str, float | None] = {GOOD_ONLY: None, "ambient": None, "vanilla": None}
            if at_chosen and kind == HEADLINE_KIND:
                targets |= {GOOD_ONLY: RECOVERY_TARGET * e["H"]["diff"] if e["H"]["diff"] > 0 else None,
                            "ambient": BEYOND_AMBIENT}  # fmt: skip
            elif at_chosen:
                targets |= {GOOD_ONLY: 0.0, "ambient": 0.0}
            for a in e["arms"]:
                if not a["default_n"] or a["arm"] not in METHODS:
                    continue
                for other, target in targets.items():
                    b = runs.get(key := f"{p}{other}_N1")
                    if other == a["arm"] or b is None or (d := pooled.pooled_difference(runs[a["run"]], b)) is None:
                        continue
                    out.append({"kind": kind, "k": e["k"], "arm": a["arm"], "a": a["run"], "vs": other, "b": key,
                                "target": target,
                                "at_largest_headroom": at_chosen, **d,
                                "verdict": pooled.verdict(d["diff"], d["ci95"], target)})  # fmt: skip
    return out


def teachers_beside_students(rows: list[dict]) -> list[dict]:
    """Per evaluated teacher (4 Heun steps, N = 1): its pooled result, its one-step student's at N = 1 and at the
    arm's default N, and student - teacher paired by episode and training seed (a method that works in the teacher
    and is lost in distillation shows a negative difference where the teacher beats good-only)."""
    teachers: dict[str, dict[int, dict]] = {}
    for r in rows:
        if r["policy_stage"] == "teacher":
            teachers.setdefault(r["base"], {})[r["train_seed"]] = r
    runs, out = by_run(rows), []
    for base, teacher in teachers.items():
        arm = arm_of(base)[2]
        entry = {"base": base, "arm": arm, "teacher": _pooled(teacher)}
        for n in sorted({1, default_n(arm)}):
            if (student := runs.get(f"{base}_N{n}")) is not None:
                entry[f"student_N{n}"] = _pooled(student)
                entry[f"student_N{n}_minus_teacher"] = pooled.pooled_difference(student, teacher)
        out.append(entry)
    return out


def _cell(p: dict | None) -> str:
    if p is None:
        return "-"
    return (f"{interval(p['avg_max_reward'], p['avg_max_reward_ci95'])}, "
            f"pc {interval(p['pc_success'], p['pc_success_ci95'], 1)} %")  # fmt: skip


def format_r(value: float | None, ci: list[float] | None = None) -> str:
    """A recovery R as the reports write it: \"+47 % [+31, +63]\", n/a where undefined."""
    if value is None:
        return "n/a"
    return f"{100 * value:+.0f} %" + ("" if ci is None else f" [{100 * ci[0]:+.0f}, {100 * ci[1]:+.0f}]")


def markdown(summary: dict) -> str:
    """The report of a setting-(d) grid (or the part of it that ran) as markdown."""
    seeds, rows, entries = summary["train_seeds"], summary["rows"], summary["headroom"]
    lines = report_c.header_lines(summary, "(d)")
    lines += ["", "Setting (d), scarce good demos: K of the demos intact (drawn by the data seed), every other one "
              "corrupted in place. H(K) = clean ceiling - good-only, paired by episode and training seed; "
              "R = (arm - good-only) / H over the seeds the three runs share, its interval the paired interval of "
              "the numerator divided by H (n/a where H <= 0; on pc_success, n/a unless its H is above 0 beyond its "
              "interval). The ceiling (`d_clean_ceiling`) is one run per "
              "training seed, the same for every K and kind."]  # fmt: skip
    for kind, (_, title) in KINDS.items():
        mine = [e for e in entries if e["kind"] == kind]
        if not mine:
            continue
        lines += ["", f"## Setting (d), {title}: headroom H(K) = ceiling - good-only", "",
                  "| K | clean ceiling | good-only | H: max_reward [95 % CI] | H: success, points [95 % CI] |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for e in mine:
            h = e["H"]
            lines.append(f"| {e['k']} | {_cell(e['ceiling'])} | {_cell(e['good_only'])} | "
                         f"{'-' if h is None else interval(h['diff'], h['ci95'], 3, True)} | "
                         f"{'-' if h is None else interval(h['success_diff'], h['success_ci95'], 1, True)} |")  # fmt: skip
        if (best := largest_headroom(entries, kind)) is not None:
            h = best["H"]
            lines += ["", f"Largest headroom: K = {best['k']}, H = {interval(h['diff'], h['ci95'], 3, True)}."]
        lines += ["", f"## Setting (d), {title}: recovery R = (arm - good-only) / H", "",
                  "| K | arm | N | avg_max_reward [95 % CI], pc_success % [95 % CI] | arm - good-only [95 % CI] | "
                  "success, points [95 % CI] | R (max_reward) [numerator's CI / H] | R (pc_success) |",
                  "|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for e in mine:
            for a in e["arms"]:
                rec = a["recovery"]
                num = rec["vs_good_only"] if rec else None
                lines.append(
                    f"| {e['k']} | {a['arm']} | {a['decoding_n']}{'' if a['default_n'] else ' (not default)'} | "
                    f"{_cell(a)} | {'-' if num is None else interval(num['diff'], num['ci95'], 3, True)} | "
                    f"{'-' if num is None else interval(num['success_diff'], num['success_ci95'], 1, True)} | "
                    f"{'-' if rec is None else format_r(rec['R'], rec['R_ci95'])} | "
                    f"{'-' if rec is None else format_r(rec['R_success'])} |")  # fmt: skip
    if found := summary.get("claims", []):
        lines += ["", "## Claims: each method at its default N against good-only, ambient and vanilla", "",
                  f"At the K of the largest headroom the targets are, for {KINDS[HEADLINE_KIND][1]}, R >= "
                  f"{100 * RECOVERY_TARGET:.0f} % of H over good-only and +{BEYOND_AMBIENT:.2f} over ambient, each with "
                  "the paired 95 % interval above 0, and for the other kinds the same signs; at every other K only "
                  "the sign is read.", "",
                  "| kind | K | a | b | target | max_reward a - b [95 % CI] | per-seed mean a - b | "
                  "success, points [95 % CI] | verdict |", "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for c in found:
            per_seed = ", ".join(f"{s}: {d:+.3f}" for s, d in c["per_seed_diff"].items())
            lines.append(f"| {KINDS[c['kind']][1]} | {c['k']} | {c['a']} | {c['b']} | {report_c.target_text(c['target'])} "
                         f"| {interval(c['diff'], c['ci95'], 3, True)} | {per_seed} | "
                         f"{interval(c['success_diff'], c['success_ci95'], 1, True)} | {c['verdict']} |")  # fmt: skip
    if teachers := summary.get("teachers", []):
        lines += ["", "## Teachers beside their one-step students (`--eval_teacher`: 4 Heun steps, N = 1)", "",
                  "| run | teacher | student, N = 1 | student - teacher (N = 1) [95 % CI] | student, default N | "
                  "student - teacher (default N) [95 % CI] |", "|---|---|---|---|---|---|"]  # fmt: skip
        for t in teachers:
            cells = []
            for n in (1, default_n(t["arm"])):
                d = t.get(f"student_N{n}_minus_teacher")
                cells += [_cell(t.get(f"student_N{n}")), "-" if d is None else interval(d["diff"], d["ci95"], 3, True)]
            if default_n(t["arm"]) == 1:  # its default is N = 1: one pair of cells
                cells[2:] = ["(N = 1)", "-"]
            lines.append(f"| {t['base']} | {_cell(t['teacher'])} | {' | '.join(cells)} |")
    runs = by_run(rows)
    if runs:
        lines += ["", "## Every run", "", *report_c.run_table(runs, list(runs), seeds)]
    return "\n".join(lines) + "\n"


def write(summary: dict, out_dir: Path, stem: str) -> None:
    """`<stem>.json` and `<stem>.md` in `out_dir`."""
    report_c.write(summary, out_dir, stem, markdown)
