"""Setting (c) of the comparison grid: in-place datasets, recipes per training seed, the dev/test protocol, the dev
sweep and its tuning file, pooled paired claims; with fake console scripts, then end to end on the micro profile
(scripted gym-pusht episodes, the real console scripts, run as forks of the script server: tests/script_server.py)."""

import dataclasses
import json
from pathlib import Path

import matplotlib.image as plt_image
import numpy as np
import pytest
from scipy import stats

from lerobot_contrastive_harness.experiments import chart_c, pooled, protocol, report_c, results, setting_c
from lerobot_contrastive_harness.experiments.config_files import flags_to_config
from lerobot_contrastive_harness.experiments.grid_c import SettingCRunner
from lerobot_contrastive_harness.experiments.variants import PROFILES, train_command

from .conftest import REPO_ROOT
from tests.grid_helpers import FakeScripts, fake_runner, spread_rewards, train_calls
from tests.processes import run_command

MICRO = PROFILES["micro"]


def _reward(run: str, n: str | None) -> float:
    """Fake rewards: contrastive recipes above the baselines, decoding +0.05, seed 1001 0.02 lower."""
    base = run.rsplit("_s", 1)[0]
    table = {"c_vanilla": 0.4, "c_good_only": 0.5, "c_ambient": 0.52, "c_binary": 0.62, "c_guided": 0.6,
             "c_ambient_ambient_sigma_min_0.1": 0.45, "c_ambient_ambient_sigma_min_0.5": 0.55}  # fmt: skip
    return table.get(base, 0.3) + (0.05 if n == "4" else 0) - (0.02 if run.endswith("_s1001") else 0)


def _runner(tmp_path, monkeypatch, role, seeds=(1000,), given=None, **kwargs):
    profile = dataclasses.replace(MICRO, eval_episodes=10, peer_max_steps=None)
    return fake_runner(SettingCRunner, FakeScripts, _reward, profile, tmp_path, monkeypatch, role, seeds, given,
                       **kwargs)  # fmt: skip


def test_every_recipe_builds_a_valid_config():
    """The flags of every recipe (default tuned values) are what ContrastiveConsistencyConfig accepts."""
    t = protocol.tuning("dev", {}, Path("none.json"))
    for _, v in setting_c.grid(t, [1000]):
        if v.is_peer:
            continue
        cfg = flags_to_config(train_command(v, MICRO, "local/x", "x", "out", "teacher")[1:])["policy"]
        contrastive = cfg.get("contrastive", {})
        assert contrastive.get("mode", "off") == v.mode, v.name
        if v.name.startswith("c_ambient_low"):
            assert contrastive["ambient_sigma_max_low"] == 0.05 and contrastive["label_conditioning"] is False
        if v.name.startswith("c_guided"):
            assert contrastive["guidance_weight"] == 1.0


def test_grid_headline_every_seed_others_once_and_best_recipe():
    t = protocol.Tuning({**protocol.tuning("dev", {}, Path("none.json")).values, "best_recipe": "binary_noised"}, {})
    names = [v.name for _, v in setting_c.grid(t, [1000, 1001, 1002])]
    for recipe in ("vanilla", "good_only", "ambient", "guided", "binary_noised"):
        assert [f"c_{recipe}_s{s}" in names for s in (1000, 1001, 1002)] == [True] * 3
    assert "c_binary_s1000" in names and "c_binary_s1001" not in names
    ceiling = next(v for _, v in setting_c.grid(t, [1000, 1001]) if v.name == "c_clean_ceiling_s1000")
    assert (
        ceiling.data == "clean"
        and ceiling.mode == "off"
        and not ceiling.good_only
        and [f"c_clean_ceiling_s{s}" in names for s in (1000, 1001, 1002)] == [True] * 3  # the reference, every seed
    )
    assert "c_bias_clean_ceiling_s1000" not in names  # one ceiling: the clean demos are the same for every grid
    assert (
        "c_bias_binary_noised_s1000" in names and "c_p50_ambient_s1000" in names and "c_p50_labels_s1000" not in names
    )
    assert names[0] == "c_vanilla_s1000" and names.index("c_diffusion_s1000") < names.index("c_vanilla_s1001")
    with pytest.raises(ValueError, match="not a contrastive recipe"):
        setting_c.grid(protocol.Tuning({**t.values, "best_recipe": "ambient"}, {}), [1000])


def test_test_role_refuses_choice_seeds_and_given_values(tmp_path):
    with pytest.raises(ValueError, match="data seed 0 was used to choose the label thresholds"):
        protocol.check_test_seeds(0, (300_000, 300_099), None)
    with pytest.raises(ValueError, match="overlap 100000..100099"):
        protocol.check_test_seeds(7, (100_050, 100_149), None)
    dev = {"role": "dev", "data_seed": 3, "eval_seeds": [400_000, 400_099]}
    with pytest.raises(ValueError, match="data seed 3 was used"):
        protocol.check_test_seeds(3, (300_000, 300_099), dev)
    protocol.check_test_seeds(7, (300_000, 300_099), dev)  # the test role's defaults pass
    with pytest.raises(ValueError, match="reads its tuned values from the dev tuning file"):
        protocol.tuning("test", {"guidance_weight": 2.0}, tmp_path / "tuning.json")
    t = protocol.tuning("test", {}, tmp_path / "tuning.json")
    assert t["guidance_weight"] == 1.0 and t.sources["guidance_weight"] == "default (not swept)"
    with pytest.raises(ValueError, match="guidance_weight: 'x' is not a float"):
        protocol.parse_value("guidance_weight", "x")


def test_selection_rule():
    assert protocol.select([{"value": 1, "avg_max_reward": 0.5}, {"value": 2, "avg_max_reward": None}]) is None
    pick = protocol.select([{"value": 1, "avg_max_reward": 0.5}, {"value": 2, "avg_max_reward": 0.6},
                            {"value": 3, "avg_max_reward": 0.6}])  # fmt: skip
    assert pick["value"] == 2  # the highest, the first of a tie


def _row(reward, key, n=10):
    rewards = spread_rewards(reward, key, n)
    return {"max_rewards": rewards, "successes": [r > reward for r in rewards],
            "avg_max_reward": float(np.mean(rewards)), "pc_success": 100 * float(np.mean([r > reward for r in rewards]))}  # fmt: skip


def test_pooled_difference_is_a_paired_t_over_every_seed():
    a = {1000: _row(0.6, "a0"), 1001: _row(0.5, "a1"), 1002: _row(0.7, "a2")}
    b = {1000: _row(0.5, "b0"), 1001: _row(0.45, "b1")}  # b lacks seed 1002: not paired
    d = pooled.pooled_difference(a, b)
    x = np.concatenate([a[s]["max_rewards"] for s in (1000, 1001)])
    y = np.concatenate([b[s]["max_rewards"] for s in (1000, 1001)])
    ci = stats.ttest_rel(x, y).confidence_interval()
    assert d["train_seeds"] == [1000, 1001] and d["n_pairs"] == 20
    assert d["diff"] == pytest.approx(0.075) and d["ci95"] == pytest.approx([ci.low, ci.high])
    assert d["per_seed_diff"] == pytest.approx({"1000": 0.1, "1001": 0.05})
    p = pooled.pooled_run(a)
    assert p["avg_max_reward"] == pytest.approx(0.6) and p["n_episodes"] == 30
    assert p["per_seed"]["1002"]["avg_max_reward"] == pytest.approx(0.7)
    assert pooled.pooled_difference(a, {1005: _row(0.5, "c")}) is None
    assert pooled.verdict(0.06, [0.01, 0.11], 0.05) == "met"
    assert pooled.verdict(0.04, [0.01, 0.07], 0.05).startswith("missed: above 0 but below the target")
    assert pooled.verdict(0.04, [-0.01, 0.09], 0.0) == "missed: within the interval"
    assert pooled.verdict(-0.04, [-0.08, -0.01], 0.05) == "missed: a is worse"
    assert pooled.verdict(-0.04, [-0.08, -0.01], None) == "no: a is worse"  # no target: only the sign is read
    assert pooled.verdict(0.02, [0.01, 0.03], None) == "yes"


def test_dev_sweep_then_test_grid_reads_its_choice(tmp_path, monkeypatch):
    dev, fake = _runner(tmp_path, monkeypatch, "dev")
    with pytest.raises(ValueError, match="at least two distinct candidates"):
        dev.run_sweep("ambient_sigma_min", [0.1])
    chosen = dev.run_sweep("ambient_sigma_min", [0.1, 0.5])
    assert chosen["value"] == 0.5 and not chosen["partial"]
    assert [c["avg_max_reward"] for c in chosen["candidates"]] == pytest.approx([0.45, 0.55])
    evals = [c for c in fake.calls if c[0] == "lerobot-eval"]
    assert len(evals) == 2 and all("--seed=200000" in c for c in evals)  # dev env seeds, default N (1) only
    assert any("--seed=1" in c for c in fake.calls if c[0] == "lerobot-contrastive-corrupt")  # dev data seed
    assert "--policy.contrastive.ambient_sigma_min=0.1" in train_calls(fake, "c_ambient_ambient_sigma_min_0.1_s1000")[0]
    saved = json.loads((tmp_path / "dev" / "tuning.json").read_text())
    assert saved["protocol"] == {"role": "dev", "data_seed": 1, "eval_seeds": [200_000, 200_009]}
    assert saved["choices"]["ambient_sigma_min"]["value"] == 0.5 and saved["choices"]["ambient_sigma_min"]["commit"]
    again, idle = _runner(tmp_path, monkeypatch, "dev")
    assert again.run_sweep("ambient_sigma_min", [0.1, 0.5])["value"] == 0.5 and idle.calls == []
    with pytest.raises(ValueError, match="with --role dev"):
        _runner(tmp_path, monkeypatch, "test")[0].run_sweep("guidance_weight", [1.0, 2.0])

    test, fake = _runner(tmp_path, monkeypatch, "test", seeds=(1000, 1001), report_dirs=[tmp_path / "published"])
    assert test.tuning.sources["ambient_sigma_min"].startswith("dev sweep")
    summary = test.run_grid({"c_vanilla", "c_good_only", "c_ambient", "c_binary", "c_labels"})
    assert "--policy.contrastive.ambient_sigma_min=0.5" in train_calls(fake, "c_ambient_s1001")[0]
    assert "--seed=1001" in train_calls(fake, "c_vanilla_s1001")[0] and train_calls(fake, "c_labels_s1001") == []
    assert all("--seed=300000" in c for c in fake.calls if c[0] == "lerobot-eval")
    assert any("--seed=7" in c for c in fake.calls if c[0] == "lerobot-contrastive-corrupt")
    assert str(tmp_path / "test" / "data") in " ".join(fake.calls[0])  # its own folder, its own data
    assert summary["protocol"] == {"role": "test", "data_seed": 7, "eval_seeds": [300_000, 300_009]}
    assert summary["labels_vs_ground_truth"]["inplace_ou30_annotated"] == {
        "episodes": 10, "corrupted": 3, "labelled_bad": 3, "bad_precision": 1.0, "bad_recall": 1.0}  # fmt: skip
    assert summary["partial"] and summary["progress"]["done"] == 2 * 4 + 2 + 1  # binary at N = 1 and 4; labels once
    found = {c["claim"]: c for c in summary["claims"]}
    vs_good = found["(c) best contrastive (binary), default N vs good-only"]
    assert vs_good["train_seeds"] == [1000, 1001] and vs_good["n_pairs"] == 20
    assert vs_good["diff"] == pytest.approx(0.17) and vs_good["verdict"] == "met"
    rows = {(r["base"], r["decoding_n"], r["train_seed"]): r for r in summary["rows"]}
    x = np.concatenate([rows[("c_binary", 4, s)]["max_rewards"] for s in (1000, 1001)])
    y = np.concatenate([rows[("c_good_only", 1, s)]["max_rewards"] for s in (1000, 1001)])
    ci = stats.ttest_rel(x, y).confidence_interval()
    assert vs_good["ci95"] == pytest.approx([ci.low, ci.high])
    assert found["(c) label conditioning alone vs vanilla"]["train_seeds"] == [1000]
    md = (tmp_path / "test" / "setting_c.md").read_text()
    assert md.startswith("# Push-T setting (c), `micro` profile, role `test` (PARTIAL")
    assert "env seeds 300000..300009" in md and "data seed 7" in md and "training seeds 1000, 1001" in md
    assert "| ambient_sigma_min | 0.5 | dev sweep (" in md and "| +0.05 |" in md
    assert f"| {vs_good['claim']} | c_binary_N4 | c_good_only_N1 | +0.05 | +0.170" in md
    assert "1000: +0.170, 1001: +0.170 |" in md and md.count("| met |") >= 1
    # The chart: a panel for the headline grid, a bar per pooled run at the pooled mean, a dot per seed.
    bars = dict(chart_c.panels(summary)["c_"])
    assert set(bars) == {"c_vanilla_N1", "c_good_only_N1", "c_ambient_N1", "c_binary_N1", "c_binary_N4", "c_labels_N1"}
    assert bars["c_binary_N4"]["avg_max_reward"] == pytest.approx(np.mean(x))
    assert list(bars["c_binary_N4"]["per_seed"]) == ["1000", "1001"] and list(bars["c_labels_N1"]["per_seed"]) == [
        "1000"
    ]
    image = plt_image.imread(tmp_path / "test" / "setting_c.png")
    assert image.shape[0] > 200 and image.shape[1] > 500 and image.std() > 0.05
    published = tmp_path / "published"  # --results_dir: the same report under the role's name
    assert (published / "setting_c_test.md").read_text() == md
    assert (published / "setting_c_test.png").read_bytes() == (tmp_path / "test" / "setting_c.png").read_bytes()


def test_a_sweep_reuses_a_finished_run_of_the_same_recipe(tmp_path, monkeypatch):
    dev, fake = _runner(tmp_path, monkeypatch, "dev")
    w = dev.run_sweep("guidance_weight", [1.0, 2.0])["value"]
    assert len(train_calls(fake, f"c_guided_guidance_weight_{w}_s1000")) == 2  # teacher, distill
    again, fake = _runner(tmp_path, monkeypatch, "dev")
    again.run_sweep("best_recipe", ["binary", "guided"])
    assert train_calls(fake, "c_guided_s1000") == [] and len(train_calls(fake, "c_binary_s1000")) == 2
    marker = json.loads((tmp_path / "dev" / "runs" / "c_guided_s1000" / "train.json").read_text())
    assert marker["same_recipe_as"] == f"c_guided_guidance_weight_{w}_s1000" and marker["variant"] == "c_guided_s1000"
    evals = [c for c in fake.calls if c[0] == "lerobot-eval"]
    assert any(f"/runs/c_guided_guidance_weight_{w}_s1000/distill/" in a for c in evals for a in c)
    # Another recipe (another training seed) is not reused; the reused marker itself is valid on resume.
    other, fake = _runner(tmp_path, monkeypatch, "dev")
    other.run_sweep("best_recipe", ["binary", "guided"], seeds=[1001])
    assert len(train_calls(fake, "c_guided_s1001")) == 2
    assert again._trained(setting_c.variant("c_", "guided", again.tuning, 1000))["same_recipe_as"]


def test_full_grid_peer_budget_and_every_target(tmp_path, monkeypatch):
    # The chart is redrawn after each of the ~35 evaluations (~10 s of matplotlib): not drawn here, its panels and
    # image are checked in test_dev_sweep_then_test_grid_reads_its_choice.
    monkeypatch.setattr(chart_c, "chart", lambda summary, path: Path(path).write_bytes(b""))
    runner, fake = _runner(tmp_path, monkeypatch, "test", seeds=(1000, 1001))
    headline = [j.name for j in runner.jobs({"headline"}) if j.name.startswith("train")]
    assert headline == [f"train c_{r}_s{s}" for s in (1000, 1001) for r in ("vanilla", "good_only", "ambient", "guided",
                                                                           "binary")]  # fmt: skip
    summary = runner.run_grid()
    assert not summary["partial"] and summary["peer"]["of"] == "c_vanilla_s1000"
    peer = train_calls(fake, "c_diffusion_s1000")
    assert len(peer) == 2 and "--policy.type=diffusion" in peer[1]
    claims = {c["claim"]: c for c in summary["claims"]}
    targets = {c: v["target"] for c, v in claims.items() if v["target"] is not None}
    assert len(targets) == 4 + 6 and all(claims[c]["verdict"] for c in targets)
    assert targets["(c) guided student, N=1 vs good-only"] == 0.03
    assert claims["(held-bias) best contrastive (binary), default N vs ambient"]["train_seeds"] == [1000]
    assert report_c.markdown(summary).count("## Setting (c)") == 3
    ceiling = train_calls(fake, "c_clean_ceiling_s1000")[0]  # its teacher
    assert f"--dataset.root={tmp_path / 'test' / 'data' / 'clean'}" in ceiling and not any(
        a.startswith("--dataset.episodes") for a in ceiling)  # fmt: skip
    assert claims["(c) clean-data ceiling vs good-only (the most the bad demos can add)"]["train_seeds"] == [1000, 1001]
    assert claims["(p = 0.5) clean-data ceiling vs good-only (the most the bad demos can add)"]["train_seeds"] == [1000]


@pytest.mark.slow
def test_micro_setting_c_dev_sweep_test_grid_two_seeds_and_resume(tmp_path, script_server):
    """A dev sweep of ambient_sigma_min, then the test grid's vanilla and ambient with two training seeds, through
    every console script on 6 scripted episodes; the test run reads the dev choice, a rerun runs nothing."""
    python = str(script_server.python_script)  # the runner and its scripts as forks of one process (conftest.py)
    base = [python, str(REPO_ROOT / "examples" / "run_pusht_comparison.py"), "--profile=micro",
            f"--output_dir={tmp_path}", "--simulate", "6", "40", "--setting", "c"]  # fmt: skip
    sweep = run_command([*base, "--role", "dev", "--sweep", "ambient_sigma_min", "0.2", "1.0"], 900)
    assert sweep.returncode == 0, sweep.stdout[-3000:] + sweep.stderr[-3000:]
    choice = json.loads((tmp_path / "dev" / "tuning.json").read_text())["choices"]["ambient_sigma_min"]
    rewards = [c["avg_max_reward"] for c in choice["candidates"]]
    assert choice["value"] == [0.2, 1.0][int(np.argmax(rewards))] and not choice["partial"]
    for c in choice["candidates"]:
        on_disk = results.episode_metrics(tmp_path / "dev" / "evals" / c["runs"][0] / "eval_info.json", 200_000)
        assert c["avg_max_reward"] == pytest.approx(on_disk["avg_max_reward"]) and on_disk["n_episodes"] == 2

    refused = run_command([*base, "--role", "test", "--ambient_sigma_min", "0.5"], 300)
    assert refused.returncode == 2 and "reads its tuned values from the dev tuning file" in refused.stderr
    test = [*base, "--role", "test", "--train_seeds", "1000", "1001", "--only", "c_vanilla", "c_ambient"]
    first = run_command(test, 900)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    assert f"--policy.contrastive.ambient_sigma_min={choice['value']}" in first.stdout
    assert "--seed=1001" in first.stdout and "--seed=7" in first.stdout  # training seed, test data seed
    summary = json.loads((tmp_path / "test" / "setting_c.json").read_text())
    assert summary["partial"] and summary["protocol"] == {"role": "test", "data_seed": 7,
                                                          "eval_seeds": [300_000, 300_001]}  # fmt: skip
    assert summary["tuning"]["ambient_sigma_min"]["source"].startswith("dev sweep")
    assert sorted(r["run"] for r in summary["rows"]) == [
        "c_ambient_s1000_N1", "c_ambient_s1001_N1", "c_vanilla_s1000_N1", "c_vanilla_s1001_N1"]  # fmt: skip
    for row in summary["rows"]:
        on_disk = results.episode_metrics(tmp_path / "test" / "evals" / row["run"] / "eval_info.json", 300_000)
        assert {k: row[k] for k in on_disk} == on_disk
    (claim,) = [c for c in summary["claims"] if c["claim"] == "(c) ambient vs vanilla"]
    rows = {r["run"]: r for r in summary["rows"]}
    x = np.concatenate([rows[f"c_ambient_s{s}_N1"]["max_rewards"] for s in (1000, 1001)])
    y = np.concatenate([rows[f"c_vanilla_s{s}_N1"]["max_rewards"] for s in (1000, 1001)])
    assert claim["train_seeds"] == [1000, 1001] and claim["diff"] == pytest.approx(np.mean(x - y))
    assert claim["ci95"] == pytest.approx(results.mean_ci95(x - y)[1])
    md = (tmp_path / "test" / "setting_c.md").read_text()
    assert "role `test` (PARTIAL" in md and "| (c) ambient vs vanilla | c_ambient_N1 | c_vanilla_N1 |" in md

    again = run_command(test, 600)
    assert again.returncode == 0 and "$ " not in again.stdout, again.stderr[-3000:]
    (tmp_path / "test" / "setting_c.md").unlink()
    report = run_command([*test, "--report_only"], 300)
    assert report.returncode == 0 and "$ " not in report.stdout, report.stderr[-3000:]
    assert json.loads((tmp_path / "test" / "setting_c.json").read_text())["rows"] == summary["rows"]
    assert (tmp_path / "test" / "setting_c.md").read_text() == md
