"""Two runs of a role report compared from the command line: paired by episode and training seed."""

import json

import numpy as np
import pytest
from scipy import stats

from lerobot_contrastive_harness.experiments import compare_runs


def _row(base: str, seed: int, rewards: list[float]) -> dict:
    return {"base": base, "decoding_n": 1, "policy_stage": "student", "train_seed": seed, "max_rewards": rewards,
            "successes": [r > 0.6 for r in rewards], "avg_max_reward": float(np.mean(rewards))}  # fmt: skip


def test_two_runs_pair_by_episode_over_their_shared_seeds(tmp_path, capsys):
    rng = np.random.default_rng(0)
    b = {s: rng.uniform(0.2, 0.8, 50) for s in (1000, 1001)}
    a = {1000: b[1000] + 0.05 + rng.normal(0, 0.02, 50), 1001: b[1001] - 0.01 + rng.normal(0, 0.02, 50)}
    rows = [_row("d_k10_a", s, a[s].tolist()) for s in a] + [_row("d_k10_b", s, b[s].tolist()) for s in b]
    rows.append(_row("d_k10_b", 1002, b[1000].tolist()))  # a seed only one run has: left out of the pairing
    path = tmp_path / "report.json"
    path.write_text(json.dumps({"rows": rows}))

    compare_runs.main([str(path), "d_k10_a_N1", "d_k10_b_N1"])
    printed = capsys.readouterr().out
    d = np.concatenate([a[s] - b[s] for s in (1000, 1001)])
    ci = stats.ttest_rel(np.concatenate([a[1000], a[1001]]), np.concatenate([b[1000], b[1001]])).confidence_interval()
    assert f"d_k10_a_N1 - d_k10_b_N1: {d.mean():+.3f} [{ci.low:+.3f}, {ci.high:+.3f}] over 100 paired" in printed
    assert f"1000: {(a[1000] - b[1000]).mean():+.3f}, 1001: {(a[1001] - b[1001]).mean():+.3f}" in printed

    with pytest.raises(SystemExit):
        compare_runs.main([str(path), "d_k10_nope_N1", "d_k10_b_N1"])
    assert "no run 'd_k10_nope_N1' in the report" in capsys.readouterr().err
    rows.append(_row("d_k10_c", 1003, b[1000].tolist()))
    with pytest.raises(ValueError, match="share no training seed"):
        compare_runs.compare({"rows": rows}, "d_k10_c_N1", "d_k10_a_N1")
