"""Setting (d), scarce good demos: the scarce_* datasets and their commands per role, the oracle's episodes from
meta/corruption.json, the grid's run names and its one ceiling per training seed, the headroom H and recovery R
with their paired intervals, the partial report and its chart; with fake console scripts, then end to end on the
micro profile (scripted gym-pusht episodes, the real console scripts, run as forks of the script server:
tests/script_server.py)."""

import dataclasses
import json
from pathlib import Path

import matplotlib.image as plt_image
import numpy as np
import pytest
from scipy import stats

from lerobot_contrastive_harness.benchmarking import render
from lerobot_contrastive_harness.experiments import carried, chart_d, protocol, report_d, results, setting_c, setting_d
from lerobot_contrastive_harness.experiments.datasets import RECIPES, Corrupt, DatasetRef, Datasets, scarce
from lerobot_contrastive_harness.experiments.grid_d import SettingDRunner
from lerobot_contrastive_harness.experiments.variants import PROFILES, variant_sheet

from .conftest import REPO_ROOT
from tests.grid_helpers import FakeScripts, fake_runner, spread_rewards, train_calls
from tests.processes import run_command

MICRO = PROFILES["micro"]
EPISODES = 100
TUNING = protocol.tuning("dev", {}, Path("none.json"))
# The ceiling, then per kind (2) and K (4): the 3 other baselines at N = 1 and each method at its decodings.
TOTAL_EVALUATIONS = 1 + 2 * 4 * (3 + sum(len(setting_d.variant("ou", 10, m, TUNING, 0).decodings)
                                         for m in setting_d.METHODS))  # fmt: skip


def _write_dataset(root: Path, corrupted: list[bool] | None = None, good: list[int] | None = None) -> None:
    (root / "meta" / "quality").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": EPISODES}))
    if corrupted is not None:
        flags = [{"episode_index": i, "corrupted": c} for i, c in enumerate(corrupted)]
        (root / "meta" / "corruption.json").write_text(json.dumps({"config": {}, "episodes": flags}))
    if good is not None:
        (root / "meta" / "quality" / "good_episodes.json").write_text(json.dumps(good))


class ScarceFakeScripts(FakeScripts):
    """FakeScripts whose datasets have EPISODES episodes: `--keep_intact=K` keeps K drawn by `--seed` intact; the
    annotator labels the intact ones good but one (its first), plus the first corrupted one (label errors)."""

    def __call__(self, cmd, log_name=None, label="", trace=None):
        if cmd[0] in ("lerobot-train", "lerobot-eval"):
            return super().__call__(cmd, log_name, label, trace)
        args = dict(a[2:].split("=", 1) for a in cmd[1:] if a.startswith("--") and "=" in a)
        with self.lock:
            self.calls.append(cmd)
        if cmd[0] == "lerobot-contrastive-import":
            _write_dataset(Path(args["root"]))
        elif cmd[0] == "lerobot-contrastive-corrupt":
            intact = np.random.default_rng(int(args["seed"])).permutation(EPISODES)[: int(args["keep_intact"])]
            _write_dataset(Path(args["new_root"]), [i not in intact for i in range(EPISODES)])
        else:  # lerobot-contrastive-annotate
            source = DatasetRef("x", Path(args["root"]))
            intact, bad = source.intact_episodes, sorted(set(range(EPISODES)) - set(source.intact_episodes))
            _write_dataset(Path(args["new_root"]), good=sorted([*intact[1:], bad[0]]))
        return 60.0


def _reward(run: str, n: str | None) -> float:
    """Fake rewards: the ceiling 0.8, good-only 0.4 + K / 400, the oracle 0.05 above it, binary halfway up (N = 4),
    vanilla 0.3."""
    base = run.rsplit("_s", 1)[0]
    if base == "d_clean_ceiling":
        return 0.8
    _, k, arm = setting_d.arm_of(base)
    good = 0.4 + k / 400
    return {"good_only": good, "oracle_good_only": good + 0.05, "vanilla": 0.3,
            "binary": (good + 0.8) / 2 if n == "4" else good}.get(arm, 0.35)  # fmt: skip


def _runner(tmp_path, monkeypatch, role="dev", seeds=(1000,), **kwargs):
    profile = dataclasses.replace(MICRO, eval_episodes=10)
    return fake_runner(SettingDRunner, ScarceFakeScripts, _reward, profile, tmp_path, monkeypatch, role, seeds,
                       **kwargs)  # fmt: skip


@pytest.mark.parametrize("role", ["dev", "test"])
def test_scarce_datasets_keep_k_intact_with_the_roles_data_seed(tmp_path, role):
    calls = []

    def run(cmd, log_name):
        calls.append(cmd)
        ScarceFakeScripts(tmp_path, _reward)(cmd, log_name)

    data = Datasets(tmp_path, run, Path("fake.zarr"), seed=protocol.ROLES[role].data_seed)
    ref = data.get("scarce_bias_k20_annotated")
    imported, corrupt, annotate = calls
    assert imported[0] == "lerobot-contrastive-import"
    assert corrupt == ["lerobot-contrastive-corrupt", "--repo_id=local/cmp_clean", f"--root={tmp_path / 'clean'}",
                       "--new_repo_id=local/cmp_scarce_bias_k20", f"--new_root={tmp_path / 'scarce_bias_k20.partial'}",
                       "--keep_intact=20", "--kind=bias", f"--seed={protocol.ROLES[role].data_seed}"]  # fmt: skip
    assert annotate == ["lerobot-contrastive-annotate", "--repo_id=local/cmp_scarce_bias_k20",
                        f"--root={tmp_path / 'scarce_bias_k20'}", "--new_repo_id=local/cmp_scarce_bias_k20_annotated",
                        f"--new_root={tmp_path / 'scarce_bias_k20_annotated.partial'}"]  # the annotator's defaults  # fmt: skip
    assert len(data.get("scarce_bias_k20").intact_episodes) == 20 and len(ref.good_episodes) == 20
    assert {name for name in RECIPES if name.startswith("scarce_")} == {
        f"{scarce(kind, k)}{suffix}" for kind in ("ou", "bias") for k in (10, 20, 40, 80) for suffix in ("", "_annotated")}  # fmt: skip
    assert RECIPES["scarce_ou_k80"] == Corrupt("clean", None, "ou", keep_intact=80)
    assert RECIPES["inplace_ou30"].keep_intact is None  # setting (c): a probability, as before
    with pytest.raises(ValueError, match="exactly one of p and keep_intact"):
        Corrupt("clean", 0.3, "ou", keep_intact=10)


def test_oracle_episodes_come_from_corruption_json(tmp_path, monkeypatch):
    ref = DatasetRef("local/x", tmp_path / "x")
    _write_dataset(ref.root, [i % 3 != 0 for i in range(EPISODES)])
    assert ref.intact_episodes == list(range(0, EPISODES, 3))

    runner, fake = _runner(tmp_path, monkeypatch)
    runner.run_grid(["good_only", "oracle_good_only"], [10], ["ou"])
    intact = runner.data.get("scarce_ou_k10").intact_episodes
    good = runner.data.get("scarce_ou_k10_annotated").good_episodes
    assert len(intact) == 10 and intact != good  # the fake labels err on two demos
    (oracle_teacher, _) = train_calls(fake, "d_k10_oracle_good_only_s1000")
    (good_teacher, _) = train_calls(fake, "d_k10_good_only_s1000")
    assert f"--dataset.episodes=[{','.join(map(str, intact))}]" in oracle_teacher
    assert f"--dataset.root={runner.out / 'data' / 'scarce_ou_k10'}" in oracle_teacher  # where the ground truth is
    assert f"--dataset.episodes=[{','.join(map(str, good))}]" in good_teacher
    marker = json.loads((runner.out / "runs" / "d_k10_oracle_good_only_s1000" / "train.json").read_text())
    assert marker["episodes"] == intact and marker["episodes_trained"] == 10
    # The command sheet's shell text reads the same list from the dataset.
    oracle = setting_d.variant("ou", 10, "oracle_good_only", TUNING, 1000)
    sheet = "\n".join(variant_sheet(oracle, MICRO, "data", "runs/o", "evals"))
    assert "data/scarce_ou_k10/meta/corruption.json" in sheet and "good_episodes.json" not in sheet
    # Markers of the runs before the field existed stay valid: it is left out of the recipe when false.
    assert "intact_only" not in runner._recipe(setting_d.variant("ou", 10, "vanilla", TUNING, 1000))["variant"]


def test_grid_run_names_arms_and_one_ceiling_per_seed():
    seeds = [1000, 1001]
    variants = [v for _, v in setting_d.grid(TUNING, seeds)]
    names = [v.name for v in variants]
    assert len(names) == len(set(names)) == len(seeds) * (1 + 2 * 4 * (len(setting_d.ARMS) - 1))
    assert [n for n in names if "ceiling" in n] == ["d_clean_ceiling_s1000", "d_clean_ceiling_s1001"]
    assert names[0] == "d_clean_ceiling_s1000" and names.index("d_bias_k80_oracle_good_only_s1001") < names.index(
        "d_k10_ambient_s1000")  # the baselines of every seed first  # fmt: skip
    for kind, pre in (("ou", "d_k20_"), ("bias", "d_bias_k20_")):
        for arm in setting_d.ARMS:
            if arm != "clean_ceiling":
                assert f"{pre}{arm}_s1001" in names and setting_d.arm_of(f"{pre}{arm}") == (kind, 20, arm)
    by = {v.name: v for v in variants}
    ceiling = by["d_clean_ceiling_s1000"]
    assert ceiling.data == "clean" and ceiling.mode == "off" and not ceiling.good_only and not ceiling.intact_only
    assert by["d_bias_k40_vanilla_s1000"].data == "scarce_bias_k40_annotated"
    assert by["d_k10_good_only_s1000"].good_only and by["d_k10_oracle_good_only_s1000"].intact_only
    assert by["d_k10_continuous_s1000"].mode == "continuous" and by["d_k10_continuous_s1000"].decodings == (1, 4)
    for arm in ("ambient", "binary", "guided", "vanilla", "good_only"):  # setting (c)'s recipes, flag for flag
        c = setting_c.variant("c_", arm, TUNING, 1000)
        d = by[f"d_k10_{arm}_s1000"]
        assert (d.mode, d.flags, d.decodings, d.good_only, d.label) == (c.mode, c.flags, c.decodings, c.good_only,
                                                                        c.label)  # fmt: skip
    assert "--policy.contrastive.guidance_weight=1.0" in by["d_k80_guided_s1000"].flags
    guided = by["d_k10_ambient_guided_w3_adds_good_share_s1000"]  # guidance below sigma_min at a fixed weight
    assert {"--policy.contrastive.ambient_guidance=true", "--policy.contrastive.guidance_weight=3.0",
            "--policy.contrastive.ambient_sigma_min=0.5"} <= set(guided.flags) and guided.decodings == (1,)  # fmt: skip
    critic = by["d_k10_ambient_critic_adds_good_share_s1000"]  # ambient's flags but the contrast, decoded at N = 4
    ambient = by["d_k10_ambient_adds_good_share_s1000"]
    assert critic.decodings == (1, 4) and set(critic.flags) ^ set(ambient.flags) == {
        "--policy.contrastive.contrast=critic", "--policy.contrastive.contrast=none"}  # fmt: skip


def _rows(run: str, seeds: dict[int, float], n: int = 1) -> list[dict]:
    out = []
    for seed, mean in seeds.items():
        rewards = spread_rewards(mean, f"{run}{seed}", 12)
        successes = [r > mean + 0.03 for r in rewards]
        out.append({"base": run, "decoding_n": n, "policy_stage": "student", "train_seed": seed, "label": run,
                    "max_rewards": rewards, "successes": successes, "avg_max_reward": float(np.mean(rewards)),
                    "pc_success": 100 * float(np.mean(successes)), "train_wall_s": 60.0,
                    "latency_ms_per_chunk": 1.0})  # fmt: skip
    return out


def _cat(rows, run, seeds, key="max_rewards"):
    return np.concatenate([np.asarray(r[key], float) for s in seeds for r in rows
                           if r["base"] == run and r["train_seed"] == s])  # fmt: skip


def test_headroom_and_recovery_are_paired_by_episode_and_seed():
    rows = (_rows("d_clean_ceiling", {1000: 0.8, 1001: 0.78}) + _rows("d_k20_good_only", {1000: 0.5, 1001: 0.52})
            + _rows("d_k20_binary", {1000: 0.62, 1001: 0.6}, 4) + _rows("d_k20_ambient", {1000: 0.45})
            + _rows("d_k40_good_only", {1000: 0.85}) + _rows("d_k40_binary", {1000: 0.8}, 4))  # fmt: skip
    entries = {(e["kind"], e["k"]): e for e in report_d.headroom(rows)}
    assert set(entries) == {("ou", 20), ("ou", 40)}  # only where good-only is evaluated
    e = entries[("ou", 20)]
    c, g = _cat(rows, "d_clean_ceiling", [1000, 1001]), _cat(rows, "d_k20_good_only", [1000, 1001])
    ci = stats.ttest_rel(c, g).confidence_interval()
    assert e["H"]["diff"] == pytest.approx(0.28) and e["H"]["ci95"] == pytest.approx([ci.low, ci.high])
    assert e["H"]["n_pairs"] == 24 and e["H"]["per_seed_diff"] == pytest.approx({"1000": 0.3, "1001": 0.26})
    sc, sg = _cat(rows, "d_clean_ceiling", [1000, 1001], "successes"), _cat(rows, "d_k20_good_only", [1000, 1001],
                                                                             "successes")  # fmt: skip
    assert e["H"]["success_diff"] == pytest.approx(100 * (sc.mean() - sg.mean()))
    assert e["ceiling"]["avg_max_reward"] == pytest.approx(0.79) and "pc_success" in e["ceiling"]
    arms = {(a["arm"], a["decoding_n"]): a for a in e["arms"]}
    binary = arms[("binary", 4)]
    assert binary["default_n"] and binary["pc_success_ci95"] and binary["avg_max_reward"] == pytest.approx(0.61)
    num = binary["recovery"]["vs_good_only"]
    b = _cat(rows, "d_k20_binary", [1000, 1001])
    ci = stats.ttest_rel(b, g).confidence_interval()
    assert num["diff"] == pytest.approx(0.1) and num["ci95"] == pytest.approx([ci.low, ci.high])
    assert binary["recovery"]["R"] == pytest.approx(0.1 / 0.28)
    assert binary["recovery"]["R_ci95"] == pytest.approx([ci.low / 0.28, ci.high / 0.28])
    # One seed only: numerator and headroom both over the seed the three runs share.
    ambient = arms[("ambient", 1)]["recovery"]
    assert ambient["vs_good_only"]["train_seeds"] == [1000] and ambient["headroom"] == pytest.approx(0.3)
    assert ambient["R"] == pytest.approx(-0.05 / 0.3)
    # No headroom (good-only above the ceiling): R is undefined, never a sign-flipped ratio.
    k40 = entries[("ou", 40)]
    assert k40["H"]["diff"] == pytest.approx(-0.05) and k40["arms"][0]["recovery"]["R"] is None
    md = report_d.markdown({"profile": "cpu", "protocol": {"role": "dev", "eval_seeds": [200_000, 200_011],
                                                           "data_seed": 1}, "train_seeds": [1000, 1001],
                            "eval_episodes": 12, "tuning": TUNING.record(), "partial": True,
                            "progress": {"done": 7, "total": 114}, "rows": rows, "headroom": list(entries.values()),
                            "profile_settings": {"teacher_steps": 4, "distill_steps": 2, "batch_size": 8}})  # fmt: skip
    assert md.startswith("# Push-T setting (d), `cpu` profile, role `dev` (PARTIAL: 7 of 114 evaluations)")
    assert "| 20 | 0.790 [" in md and "Largest headroom: K = 20, H = +0.280 [" in md
    assert "| 20 | binary | 4 | 0.610 [" in md and f"| +0.100 [{ci.low:+.3f}, {ci.high:+.3f}] |" in md
    assert f"| {100 * 0.1 / 0.28:+.0f} % [{100 * ci.low / 0.28:+.0f}, {100 * ci.high / 0.28:+.0f}] |" in md
    assert "| 40 | binary | 4 |" in md and "| n/a |" in md


def test_claims_take_the_targets_at_the_largest_headroom_and_the_sign_elsewhere():
    rows = (_rows("d_clean_ceiling", {1000: 0.8}) + _rows("d_k20_good_only", {1000: 0.5})
            + _rows("d_k20_ambient_balanced", {1000: 0.7}) + _rows("d_k20_ambient", {1000: 0.45})
            + _rows("d_k20_binary", {1000: 0.55}, 4) + _rows("d_k20_binary", {1000: 0.9}, 1)
            + _rows("d_k20_vanilla", {1000: 0.4}) + _rows("d_k40_good_only", {1000: 0.7})
            + _rows("d_k40_ambient_balanced", {1000: 0.6}) + _rows("d_bias_k20_good_only", {1000: 0.5})
            + _rows("d_bias_k20_ambient_balanced", {1000: 0.6}))  # fmt: skip
    entries = report_d.headroom(rows)
    found = {(c["k"], c["arm"], c["b"]): c for c in report_d.claims(rows, entries)}
    # K = 20 has the largest headroom (0.3): R >= 50 % is a difference of 0.15, and +0.03 over ambient.
    best = found[(20, "ambient_balanced", "d_k20_good_only_N1")]
    assert best["at_largest_headroom"] and best["target"] == pytest.approx(0.15) and best["diff"] == pytest.approx(0.2)
    assert found[(20, "ambient_balanced", "d_k20_ambient_N1")]["target"] == report_d.BEYOND_AMBIENT
    assert found[(20, "ambient_balanced", "d_k20_vanilla_N1")]["target"] is None
    # Judged at its default N (4): the better N = 1 run is not what the claim reads.
    binary = found[(20, "binary", "d_k20_good_only_N1")]
    assert binary["a"] == "d_k20_binary_N4" and binary["diff"] == pytest.approx(0.05)
    assert binary["verdict"] != "met"
    assert (20, "ambient", "d_k20_ambient_N1") not in found  # never an arm against itself
    # K = 40: no target, the sign only (good-only above the arm: harm where good demos are plentiful).
    harm = found[(40, "ambient_balanced", "d_k40_good_only_N1")]
    assert harm["target"] is None and not harm["at_largest_headroom"] and harm["verdict"] == "no: a is worse"
    assert not any(c["arm"] in ("vanilla", "good_only", "oracle_good_only") for c in found.values())
    # The second kind at its largest headroom: the same signs, not the headline's numbers.
    bias = [c for c in report_d.claims(rows, entries) if c["kind"] == "bias"]
    assert [(c["b"], c["target"], c["at_largest_headroom"]) for c in bias] == [("d_bias_k20_good_only_N1", 0.0, True)]
    md = report_d.markdown({"profile": "cpu", "protocol": {"role": "test", "eval_seeds": [300_000, 300_011],
                                                           "data_seed": 7}, "train_seeds": [1000],
                            "eval_episodes": 12, "tuning": TUNING.record(), "partial": False,
                            "progress": {"done": 9, "total": 9}, "rows": rows, "headroom": entries,
                            "claims": list(found.values()),
                            "profile_settings": {"teacher_steps": 4, "distill_steps": 2, "batch_size": 8}})  # fmt: skip
    assert "| OU noise | 20 | d_k20_ambient_balanced_N1 | d_k20_good_only_N1 | +0.15 | +0.200 [" in md
    assert "| OU noise | 40 | d_k40_ambient_balanced_N1 | d_k40_good_only_N1 | - | -0.100 [" in md
    # The docs' summary: the largest headroom's runs per kind, the targeted claims and the no-harm rows elsewhere.
    text = render.setting_d_headline({"protocol": {"role": "test", "eval_seeds": [300_000, 300_011], "data_seed": 7},
                                      "train_seeds": [1000], "eval_episodes": 12, "partial": False,
                                      "progress": {"done": 9, "total": 9}, "headroom": entries,
                                      "claims": report_d.claims(rows, entries)})  # fmt: skip
    assert "OU noise, K = 20 (the largest headroom)" in text and "held-bias noise, K = 20" in text
    assert "| `d_k20_binary_N4` | 0.550 [" in text and "d_k20_binary_N1" not in text  # the default N only
    assert "| `d_k20_ambient_balanced_N1` | 0.700 [" in text and "| +67 % [" in text  # R = 0.2 / 0.3
    assert "| OU noise, 20 | `d_k20_ambient_balanced_N1` vs `d_k20_ambient_N1` | +0.03 | +0.250 [" in text
    assert "| OU noise, 40 | `d_k40_ambient_balanced_N1` vs `d_k40_good_only_N1` | - | -0.100 [" in text
    assert "vs `d_k20_vanilla_N1`" not in text and "PARTIAL" not in text  # no target: in the full report only
    assert render.setting_d_headline(None).startswith("Not measured yet")


def test_baseline_sweep_trains_the_ceiling_once_reports_partial_and_resumes(tmp_path, monkeypatch):
    runner, fake = _runner(tmp_path, monkeypatch, report_dirs=[tmp_path / "published"])
    with pytest.raises(ValueError, match=r"unknown setting-\(d\) arms \['nope'\]"):
        runner.jobs(["nope"])
    summary = runner.run_grid(list(setting_d.BASELINES), [10, 20], ["ou"])
    assert len(train_calls(fake, "d_clean_ceiling_s1000")) == 2  # teacher, distill: once for both K
    assert {c[0] for c in fake.calls} >= {"lerobot-contrastive-corrupt", "lerobot-contrastive-annotate"}
    assert all("--seed=1" in c for c in fake.calls if c[0] == "lerobot-contrastive-corrupt")  # the dev data seed
    assert all("--seed=200000" in c for c in fake.calls if c[0] == "lerobot-eval")
    assert sorted(p.name for p in (runner.out / "data").iterdir()) == [
        "clean", "scarce_ou_k10", "scarce_ou_k10_annotated", "scarce_ou_k20", "scarce_ou_k20_annotated"]  # fmt: skip
    assert len(list((runner.out / "runs").iterdir())) == 7  # only what was asked
    assert [r["run"] for r in summary["rows"]] == ["d_clean_ceiling_s1000_N1"] + [
        f"d_k{k}_{arm}_s1000_N1" for k in (10, 20) for arm in ("vanilla", "good_only", "oracle_good_only")]  # fmt: skip
    assert summary["partial"] and summary["progress"] == {"done": 7, "total": TOTAL_EVALUATIONS}
    assert summary["protocol"] == {"role": "dev", "data_seed": 1, "eval_seeds": [200_000, 200_009]}
    labels = summary["labels_vs_ground_truth"]["scarce_ou_k10_annotated"]
    assert labels == {"episodes": 100, "corrupted": 90, "labelled_bad": 90, "bad_precision": pytest.approx(89 / 90),
                      "bad_recall": pytest.approx(89 / 90)}  # fmt: skip
    heads = {e["k"]: e for e in summary["headroom"]}
    assert heads[10]["H"]["diff"] == pytest.approx(0.8 - 0.425) and heads[20]["H"]["diff"] == pytest.approx(0.35)
    assert heads[10]["ceiling"] == heads[20]["ceiling"]  # the same run for every K
    oracle = next(a for a in heads[20]["arms"] if a["arm"] == "oracle_good_only")
    assert oracle["recovery"]["R"] == pytest.approx(0.05 / 0.35)
    md = (runner.out / "setting_d.md").read_text()
    assert f"role `dev` (PARTIAL: 7 of {TOTAL_EVALUATIONS} evaluations)" in md and "| d_clean_ceiling_N1 |" in md
    assert "| 10 | oracle_good_only | 1 |" in md
    image = plt_image.imread(runner.out / "setting_d.png")
    assert image.shape[0] > 300 and image.shape[1] > 600 and image.std() > 0.05
    plotted = chart_d.lines(summary)
    assert [k for k, _ in plotted["ou"]["good_only"]] == [10, 20] and "bias" not in plotted
    published = tmp_path / "published"
    assert (published / "setting_d_dev.md").read_text() == md
    assert json.loads((published / "setting_d_dev.json").read_text())["partial"] is True
    assert (published / "setting_d_dev.png").read_bytes() == (runner.out / "setting_d.png").read_bytes()

    again, idle = _runner(tmp_path, monkeypatch)
    assert again.run_grid(list(setting_d.BASELINES), [10, 20], ["ou"])["rows"] == summary["rows"]
    assert idle.calls == []  # every run finished: nothing runs again
    test, fake = _runner(tmp_path, monkeypatch, role="test")
    test.run_grid(["clean_ceiling", "vanilla"], [10], ["bias"])
    assert all("--seed=7" in c for c in fake.calls if c[0] == "lerobot-contrastive-corrupt")
    assert all("--seed=300000" in c for c in fake.calls if c[0] == "lerobot-eval")
    assert train_calls(fake, "d_bias_k10_vanilla_s1000") and not train_calls(fake, "d_k10_vanilla_s1000")


def test_an_earlier_report_stands_in_for_runs_not_on_disk_where_the_recipe_matches(tmp_path, monkeypatch):
    first, _ = _runner(tmp_path / "first", monkeypatch)
    earlier = first.run_grid(["clean_ceiling", "good_only", "ambient"], [10], ["ou"])
    report = first.out / "setting_d.json"

    # Another machine, an empty folder, ambient_sigma_min given otherwise: good-only is carried, ambient is not
    # (its flags differ), and the new ambient run pairs against the carried good-only episode by episode.
    second, fake = _runner(tmp_path / "second", monkeypatch, given={"ambient_sigma_min": 2.0}, carry=report)
    summary = second.run_grid(["ambient"], [10], ["ou"])
    assert [c for c in fake.calls if c[0] == "lerobot-train"] and not train_calls(fake, "d_k10_good_only_s1000")
    rows = {r["run"]: r for r in summary["rows"]}
    old = {r["run"]: r for r in earlier["rows"]}
    carried = rows["d_k10_good_only_s1000_N1"]
    assert carried["carried_from"]["file"] == str(report) and carried["max_rewards"] == old[
        "d_k10_good_only_s1000_N1"]["max_rewards"]  # fmt: skip
    assert "carried_from" not in rows["d_k10_ambient_s1000_N1"]
    assert "--policy.contrastive.ambient_sigma_min=2.0" in rows["d_k10_ambient_s1000_N1"]["flags"]
    assert summary["carried"]["runs"] == ["d_clean_ceiling_s1000_N1", "d_k10_good_only_s1000_N1"]
    ambient = next(a for a in summary["headroom"][0]["arms"] if a["arm"] == "ambient")
    assert ambient["recovery"]["vs_good_only"]["n_pairs"] == 10
    assert summary["labels_vs_ground_truth"] == earlier["labels_vs_ground_truth"]
    md = (second.out / "setting_d.md").read_text()
    assert "2 of the evaluations below (teachers' included) are carried from an earlier report" in md
    # Carried twice, a row keeps its first source.
    third, _ = _runner(
        tmp_path / "third", monkeypatch, given={"ambient_sigma_min": 2.0}, carry=second.out / "setting_d.json"
    )
    again = {r["run"]: r for r in third.report()["rows"]}
    assert again["d_k10_good_only_s1000_N1"]["carried_from"]["file"] == str(report)
    assert again["d_k10_ambient_s1000_N1"]["carried_from"]["file"] == str(second.out / "setting_d.json")

    # Without the value given, a grid on a machine without the dev tuning file takes the carried report's, so its
    # ambient row is carried too; a value the report took as a default stays a default.
    fourth, _ = _runner(tmp_path / "fourth", monkeypatch, carry=second.out / "setting_d.json")
    assert fourth.tuning["ambient_sigma_min"] == 2.0 and fourth.tuning.sources["ambient_sigma_min"] == (
        f"carried from {second.out / 'setting_d.json'} (given)")  # fmt: skip
    assert fourth.tuning.sources["guidance_weight"] == "default (not swept)"
    assert "d_k10_ambient_s1000_N1" in fourth.report()["carried"]["runs"]

    with pytest.raises(ValueError, match=r"its protocol .* is not this grid's"):  # other seeds: not comparable
        _runner(tmp_path / "test", monkeypatch, role="test", carry=report)
    with pytest.raises(ValueError, match="no such report"):
        _runner(tmp_path / "x", monkeypatch, carry=tmp_path / "missing.json")


@pytest.mark.slow
def test_micro_setting_d_oracle_and_ceiling_end_to_end_and_resume(tmp_path, script_server):
    """The ceiling and the oracle good-only at K = 10 of 12 scripted episodes, through every console script (the
    oracle's episodes from the corruption CLI's own meta/corruption.json); a rerun runs nothing."""
    python = str(script_server.python_script)  # the runner and its scripts as forks of one process (conftest.py)
    cmd = [python, str(REPO_ROOT / "examples" / "run_pusht_comparison.py"), "--profile=micro",
           f"--output_dir={tmp_path}", "--simulate", "12", "40", "--setting", "d", "--role", "dev", "--k", "10",
           "--kind", "ou", "--only", "oracle_good_only", "clean_ceiling", f"--results_dir={tmp_path / 'published'}"]  # fmt: skip
    first = run_command(cmd, 600)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    assert "--keep_intact=10 --kind=ou --seed=1" in first.stdout and "--seed=200000" in first.stdout
    summary = json.loads((tmp_path / "published" / "setting_d_dev.json").read_text())
    assert summary["partial"] and sorted(r["run"] for r in summary["rows"]) == [
        "d_clean_ceiling_s1000_N1", "d_k10_oracle_good_only_s1000_N1"]  # fmt: skip
    assert summary["headroom"] == []  # no good-only yet: no headroom to read
    for row in summary["rows"]:
        on_disk = results.episode_metrics(tmp_path / "dev" / "evals" / row["run"] / "eval_info.json", 200_000)
        assert {k: row[k] for k in on_disk} == on_disk and on_disk["n_episodes"] == 2
    oracle = json.loads((tmp_path / "dev" / "runs" / "d_k10_oracle_good_only_s1000" / "train.json").read_text())
    truth = json.loads((tmp_path / "dev" / "data" / "scarce_ou_k10" / "meta" / "corruption.json").read_text())
    assert oracle["episodes"] == [e["episode_index"] for e in truth["episodes"] if not e["corrupted"]]
    assert len(oracle["episodes"]) == 10 and oracle["dataset"].endswith("/data/scarce_ou_k10")
    ceiling = json.loads((tmp_path / "dev" / "runs" / "d_clean_ceiling_s1000" / "train.json").read_text())
    assert ceiling["episodes"] is None and ceiling["dataset"].endswith("/data/clean")
    md = (tmp_path / "dev" / "setting_d.md").read_text()
    assert f"role `dev` (PARTIAL: 2 of {TOTAL_EVALUATIONS} evaluations)" in md and "| d_k10_oracle_good_only_N1 |" in md
    png = tmp_path / "dev" / "setting_d.png"
    assert (tmp_path / "published" / "setting_d_dev.png").read_bytes() == png.read_bytes()
    again = run_command(cmd, 300)
    assert again.returncode == 0 and "$ " not in again.stdout, again.stderr[-3000:]
    assert json.loads((tmp_path / "dev" / "setting_d.json").read_text())["rows"] == summary["rows"]


def test_teachers_are_reported_beside_their_students_without_changing_progress(tmp_path, monkeypatch):
    """--eval_teacher: each arm's teacher is evaluated (N = 1) after its student; the report pairs student - teacher
    by episode and seed, and the grid's progress still counts the students only."""
    runner, fake = _runner(tmp_path, monkeypatch)
    runner.eval_teacher = True
    summary = runner.run_grid(["good_only", "binary"], [10], ["ou"])
    teacher_evals = [c for c in fake.calls if c[0] == "lerobot-eval" and any(a.endswith("_teacher") for a in c)]
    assert len(teacher_evals) == 2
    assert summary["progress"] == {"done": 3, "total": TOTAL_EVALUATIONS}  # good-only N1, binary N1 and N4
    by_base = {t["base"]: t for t in summary["teachers"]}
    assert set(by_base) == {"d_k10_good_only", "d_k10_binary"}
    binary = by_base["d_k10_binary"]
    assert {"student_N1", "student_N4", "student_N1_minus_teacher", "student_N4_minus_teacher"} <= set(binary)
    assert "student_N4" not in by_base["d_k10_good_only"]
    expected = binary["student_N4"]["avg_max_reward"] - binary["teacher"]["avg_max_reward"]
    assert binary["student_N4_minus_teacher"]["diff"] == pytest.approx(expected)
    md = (runner.out / "setting_d.md").read_text()
    assert "## Teachers beside their one-step students" in md and "| d_k10_binary |" in md
    assert all(r["run"] != "d_k10_binary_s1000_teacher" for r in summary["headroom"][0]["arms"])  # not an arm


def test_a_profile_field_added_since_the_earlier_report_carries_only_at_its_off_default(tmp_path):
    grid = {"setting": "d", "protocol": {"role": "dev"}, "eval_episodes": 100,
            "profile_settings": {"teacher_steps": 1000, "eval_episode_length": None}}  # fmt: skip
    report = tmp_path / "setting_d_dev.json"
    older = {**grid, "profile_settings": {"teacher_steps": 1000}, "rows": [{"run": "d_k10_good_only_s1000_N1"}]}
    report.write_text(json.dumps(older))
    assert list(carried.load(report, grid).rows) == ["d_k10_good_only_s1000_N1"]
    with pytest.raises(ValueError, match=r"its profile_settings .* is not this grid's"):  # the field set: other runs
        carried.load(report, {**grid, "profile_settings": {"teacher_steps": 1000, "eval_episode_length": 50}})
    with pytest.raises(ValueError, match=r"its profile_settings .* is not this grid's"):
        carried.load(report, {**grid, "profile_settings": {"teacher_steps": 2000, "eval_episode_length": None}})
