"""Setting (d)'s recovery R: read on pc_success only where its headroom is measured."""

import numpy as np

from lerobot_contrastive_harness.experiments.report_d import recovery


def run(rewards: list[float], successes: list[int]) -> dict[int, dict]:
    return {1000: {"max_rewards": rewards, "successes": successes}}


def test_recovery_on_pc_success_needs_a_headroom_beyond_its_interval():
    rng = np.random.default_rng(0)
    good = rng.uniform(0.2, 0.5, 100).tolist()
    ceiling = [r + 0.3 for r in good]
    arm = [r + 0.15 for r in good]
    one_success = [1] + [0] * 99  # the ceiling's single extra success: a headroom of 1 point, within its interval
    rec = recovery(run(arm, [0] * 100), run(good, [0] * 100), run(ceiling, one_success))
    assert abs(rec["R"] - 0.5) < 1e-9
    assert rec["R_success"] is None
    many = [1] * 40 + [0] * 60
    rec = recovery(run(arm, [1] * 20 + [0] * 80), run(good, [0] * 100), run(ceiling, many))
    assert abs(rec["R_success"] - 0.5) < 1e-9
