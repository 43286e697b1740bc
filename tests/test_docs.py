"""The user docs: results tables equal their rendering from benchmarks/results, links resolve, README stays short,
no tracked file speaks of sessions or issue numbers, every results file records where it came from."""

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from lerobot_contrastive_harness.benchmarking import render
from lerobot_contrastive_harness.experiments import pooled, report_c
from lerobot_contrastive_harness.experiments.results import interval
from lerobot_contrastive_harness.run_info import git_commit

REPO = Path(__file__).resolve().parents[1]
DOCS = render.documents(REPO)
# Markdown links and images: [text](target) / ![alt](target); the target up to a space or the closing parenthesis.
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
HISTORY = re.compile(r"\bsessions? [0-9]|\bissues? #?[0-9]+|\bissue-[0-9]", re.IGNORECASE)
MAIN_JOB = {"command": "bash scripts/main.sh", "commit": "abc1234def", "machine": "x86_64, 2 logical CPUs, Test CPU",
            "date": "2026-01-01T00:00:00+00:00", "wall_s": 1500.0, "stages": {"setup_s": 120.0, "teacher_s": 600.0},
            "result": {"avg_max_reward": 0.7891, "pc_success": 2.0, "n_episodes": 50, "num_candidates": 4}}  # fmt: skip


def tracked_files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: no list of tracked files")
    return out.splitlines()


def test_the_docs_have_results_blocks():
    names = {doc.relative_to(REPO).as_posix() for doc in DOCS}
    assert {"README.md", "benchmarks/README.md", "docs/results.md"} <= names
    assert (
        "<!-- results:setting_c_headline benchmarks/results/setting_c_test.json -->" in (REPO / "README.md").read_text()
    )


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(REPO).as_posix())
def test_committed_tables_equal_their_rendering(doc):
    _, stale = render.render_text(doc.read_text(), REPO)
    assert not stale, (
        f"stale results blocks in {doc.name}: {stale}; run python -m lerobot_contrastive_harness.benchmarking.render"
    )


def test_check_exits_1_naming_a_stale_block_and_the_rewrite_fixes_it(tmp_path, capsys):
    (tmp_path / "benchmarks/results").mkdir(parents=True)
    (tmp_path / "benchmarks/results/main_job.json").write_text(json.dumps(MAIN_JOB))
    readme = tmp_path / "README.md"
    readme.write_text(
        "# x\n<!-- results:main_job benchmarks/results/main_job.json -->\nold numbers\n<!-- /results -->\n"
    )
    assert render.main(["--check", "--root", str(tmp_path)]) == 1
    assert "README.md: main_job benchmarks/results/main_job.json" in capsys.readouterr().out
    assert "old numbers" in readme.read_text()  # --check writes nothing
    assert render.main(["--root", str(tmp_path)]) == 0
    text = readme.read_text()
    assert "old numbers" not in text and "25.0 min" in text and "0.789" in text and "| teacher | 10.0 |" in text
    assert "commit abc1234" in text and "2026-01-01" in text and "`bash scripts/main.sh`" in text
    assert render.main(["--check", "--root", str(tmp_path)]) == 0


def test_results_not_measured_yet_render_a_line_saying_so(tmp_path):
    for renderer, name in (("main_job", "main_job"), ("test_suite", "test_suite"), ("test_suite_counts", "test_suite"),
                           ("main_job_runs", "main_job_runs")):  # fmt: skip
        text = render.render_block(renderer, f"benchmarks/results/{name}.json", tmp_path)
        assert text.startswith("Not measured yet") and f"{name}.json" in text
    with pytest.raises(FileNotFoundError, match="latency.json"):
        render.render_block("latency", "benchmarks/results/latency.json", tmp_path)
    with pytest.raises(KeyError, match="unknown renderer 'nope'"):
        render.render_block("nope", "benchmarks/results/latency.json", tmp_path)


def test_the_test_suite_renderer_lists_counts_and_the_slowest_tests():
    payload = {"wall_s": 600.0, "passed": 280, "failed": 1, "skipped": 6,
               "slowest": [{"test": "tests/test_x.py::test_a", "s": 95.4}]}  # fmt: skip
    text = render.test_suite(payload)
    assert "**10.0 min**: 280 passed, 1 failed, 6 skipped" in text and "| `tests/test_x.py::test_a` | 95 |" in text
    assert render.test_suite_counts(payload) == "**10.0 min**: 280 passed, 1 failed, 6 skipped.\n"


def test_train_throughput_renders_whatever_rows_it_has():
    payload = {"torch_threads": 2, "batch_size": 64,
               "results": {"cpu": {"unet": {"down_dims": [64, 128, 256]}, "rows": {
                   "cc teacher, k=4": {"samples_per_s": 129.2, "step_s": {"median": 0.4957},
                                       "samples_per_s_vs_diffusion": 0.33}}}},
               "rows": [{"name": "before", "samples_per_s": 100.0}, {"name": "after", "samples_per_s": 150.0}]}  # fmt: skip
    text = render.train_throughput(payload)
    assert "| cc teacher, k=4 | 129.2 | 0.496 |" in text
    assert "| before | 100 |" in text and "| after | 150 |" in text


def _eval_row(base: str, seed: int, rewards: list[float]) -> dict:
    return {"base": base, "label": base.removeprefix("c_"), "decoding_n": 1, "policy_stage": "student",
            "train_seed": seed, "max_rewards": rewards, "successes": [r > 0.95 for r in rewards],
            "avg_max_reward": sum(rewards) / len(rewards),
            "pc_success": 100.0 * sum(r > 0.95 for r in rewards) / len(rewards)}  # fmt: skip


def test_setting_c_renderers_show_the_sweep_choice_and_the_pooled_claims():
    sweep = {"key": "guidance_weight", "eval_seeds": [200_000, 200_049], "data_seed": 1, "train_seeds": [1000],
             "rule": "highest dev avg_max_reward", "partial": True,
             "candidates": [{"value": 0.5, "decoding_n": 1, "avg_max_reward": 0.61, "pc_success": 4.0},
                            {"value": 2, "decoding_n": 1, "avg_max_reward": None, "pc_success": None}]}  # fmt: skip
    text = render.setting_c_sweep(sweep)
    assert "PARTIAL" in text and "| `0.5` | 1 | 0.610 | 4 % |  |" in text and "| `2` | 1 | - | - |  |" in text
    sweep.update(partial=False, value=2, candidates=[sweep["candidates"][0], {**sweep["candidates"][0], "value": 2}])
    text = render.setting_c_sweep(sweep)
    assert "Chosen: `2`" in text and "| `2` | 1 | 0.610 | 4 % | chosen |" in text and "PARTIAL" not in text

    rng = np.random.default_rng(0)
    rows = [_eval_row(base, seed, rng.uniform(0.3, 1.0, 6).round(3).tolist())
            for base in ("c_good_only", "c_vanilla") for seed in (1000, 1001)]  # fmt: skip
    found = report_c.claims(rows, "binary")
    (claim,) = [c for c in found if c["claim"] == "(c) good-only vs vanilla"]
    runs = report_c.by_run(rows)
    d = pooled.pooled_difference(runs["c_good_only_N1"], runs["c_vanilla_N1"])
    payload = {"protocol": {"role": "test", "eval_seeds": [300_000, 300_005], "data_seed": 7},
               "train_seeds": [1000, 1001], "partial": True, "progress": {"done": 4, "total": 40}, "claims": found}  # fmt: skip
    text = render.setting_c_claims(payload)
    assert "PARTIAL: 4 of 40 evaluations" in text and "training seeds 1000, 1001" in text
    per_seed = ", ".join(f"{v:+.3f}" for v in d["per_seed_diff"].values())
    assert f"| (c) good-only vs vanilla | - | {interval(d['diff'], d['ci95'], 3, True)} | {per_seed} |" in text
    assert text.count("\n| (c)") == len(found) == 1
    assert "No claim" in render.setting_c_claims({**payload, "claims": []})
    assert all(r(None).startswith("Not measured yet")
               for r in (render.setting_c_sweep, render.setting_c_claims, render.setting_c_runs,
                         render.setting_c_headline))  # fmt: skip
    runs_text = render.setting_c_runs({**payload, "rows": rows[:3], "eval_episodes": 6})
    good = pooled.pooled_run(runs["c_good_only_N1"])
    assert (f"| `c_good_only_N1` | {rows[0]['label']} | {rows[0]['avg_max_reward']:.3f} (") in runs_text
    assert interval(good["avg_max_reward"], good["avg_max_reward_ci95"]) in runs_text
    assert "| `c_vanilla_N1` |" in runs_text and runs_text.rstrip().endswith("|") and " | - | " in runs_text
    headline = {**payload, "rows": [{**r, "grid": "headline"} for r in rows], "eval_episodes": 6, "profile": "cpu"}
    text = render.setting_c_headline(headline)
    assert "Role `test`: env seeds 300000..300005" in text and "nothing was chosen" in text and "PARTIAL" in text
    assert text.count("| `c_good_only_N1` |") == 1 and "| `c_vanilla_N1` |" in text
    assert "| claim" not in text  # the one claim has no target: the README lists only the numbers to reach
    (target,) = [c for c in found if c["claim"] == "(c) good-only vs vanilla"]
    text = render.setting_c_headline({**headline, "claims": [{**target, "target": 0.05}]})
    assert (
        f"| (c) good-only vs vanilla | +0.05 | {interval(d['diff'], d['ci95'], 3, True)} | {target['verdict']} |"
        in text
    )
    assert "No headline run" in render.setting_c_headline({**headline, "rows": []})
    sign = render.setting_c_headline({**headline, "claims": [{**target, "target": 0.0}]})  # "same sign" is a target
    assert f"| (c) good-only vs vanilla | sign | {interval(d['diff'], d['ci95'], 3, True)} |" in sign
    for grid, shown in (("ceiling", True), ("other", False)):  # the ceiling beside the headline, not other recipes
        regrouped = [{**r, "grid": grid} if r["base"] == "c_vanilla" else r for r in headline["rows"]]
        assert ("| `c_vanilla_N1` |" in render.setting_c_headline({**headline, "rows": regrouped})) == shown


def test_the_readme_stays_short():
    lines = len((REPO / "README.md").read_text().splitlines())
    assert lines <= 300, f"README.md has {lines} lines; move details to docs/"


def test_no_tracked_file_speaks_of_sessions_or_issue_numbers():
    found = []
    for name in tracked_files():
        path = REPO / name
        if not path.is_file():
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:  # images, binaries
            continue
        found += [f"{name}:{i}: {line.strip()[:80]}" for i, line in enumerate(text.splitlines(), 1)
                  if HISTORY.search(line)]  # fmt: skip
    assert not found, "history belongs in git, not in files:\n" + "\n".join(found)


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(REPO).as_posix())
def test_every_relative_link_points_to_an_existing_file(doc):
    broken = []
    for target in LINK.findall(doc.read_text()):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):  # https:, mailto:, anchors in the same page
            continue
        path = target.split("#", 1)[0]
        if not (doc.parent / path).exists():
            broken.append(target)
    assert not broken, f"{doc.name} links to missing files: {broken}"


def test_every_results_file_records_commit_machine_date_and_command():
    missing = {}
    for path in sorted((REPO / "benchmarks/results").rglob("*.json")):
        payload = json.loads(path.read_text())
        lacks = [
            key
            for key in ("commit", "machine", "date", "command")
            if not (isinstance(payload, dict) and payload.get(key))
        ]
        if lacks:
            missing[path.relative_to(REPO).as_posix()] = lacks
    assert not missing, f"results files without their provenance: {missing}"


def test_the_provenance_line_names_commit_date_machine_and_command_without_the_runs_note():
    payload = {"commit": "0123456789abcdef+dirty", "date": "2026-02-03T04:05:06+00:00", "machine": "x86_64, Test CPU",
               "command": ".venv/bin/python benchmarks/latency.py --threads 2 --note 'Idle machine, 2 threads.'",
               "provenance_note": "commit recorded later from git"}  # fmt: skip
    line = render.provenance(payload, "benchmarks/results/latency.json")
    assert "commit 0123456+dirty, x86_64, Test CPU, 2026-02-03" in line
    assert "`.venv/bin/python benchmarks/latency.py --threads 2`" in line and "Idle" not in line
    assert "(commit recorded later from git)" in line


def test_benchmarks_readme_names_every_benchmark_script():
    text = (REPO / "benchmarks/README.md").read_text()
    scripts = [p.name for p in sorted((REPO / "benchmarks").iterdir()) if p.suffix in (".py", ".sh")]
    unnamed = [name for name in scripts if not re.search(rf"\b{re.escape(name)}\b", text)]
    assert scripts and not unnamed, f"benchmarks/README.md does not name: {unnamed}"


def test_a_run_that_rewrites_its_result_files_is_not_dirty(tmp_path, monkeypatch):
    """git_commit: a changed tracked file under benchmarks/results/ (written by the measuring run) is not "+dirty";
    a changed code file is, from any folder of the checkout."""
    git = ["git", "-c", "user.email=t@t", "-c", "user.name=t"]
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    (tmp_path / "benchmarks" / "results" / "x.json").write_text("{}")
    (tmp_path / "code.py").write_text("a = 1\n")
    for cmd in (["init", "-q"], ["add", "."], ["commit", "-qm", "init"]):
        subprocess.run([*git, *cmd], cwd=tmp_path, check=True)
    monkeypatch.chdir(tmp_path / "benchmarks")
    (tmp_path / "benchmarks" / "results" / "x.json").write_text('{"new": 1}')
    assert not git_commit().endswith("+dirty") and len(git_commit()) == 40
    (tmp_path / "code.py").write_text("a = 2\n")
    assert git_commit().endswith("+dirty")
