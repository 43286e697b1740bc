"""Statistics over training seeds: per-seed means beside intervals pooled over seeds, and claims with targets.

A run measured with several training seeds has one evaluation per seed on the same env seeds. Pooled values
concatenate the episodes of every seed (Student t over all of them for avg_max_reward, Wilson for pc_success);
the interval is over episodes, so it does not include the spread between training seeds, which the per-seed
means beside it show. A claim "a beats b" pairs a and b by episode (same env seed) and training seed, pools the
differences over the seeds both have, and reads a paired t interval over all of them.
"""

from __future__ import annotations

import numpy as np

from lerobot_contrastive_harness.experiments.results import mean_ci95, sign_verdict, success_ci95


def pooled_run(by_seed: dict[int, dict]) -> dict:
    """Per-seed means and pooled statistics of one run (`by_seed`: training seed -> evaluation row)."""
    seeds = sorted(by_seed)
    rewards = np.concatenate([by_seed[s]["max_rewards"] for s in seeds])
    successes = np.concatenate([by_seed[s]["successes"] for s in seeds]).astype(bool)
    reward, reward_ci = mean_ci95(rewards)
    success, success_ci = success_ci95(successes)
    return {"train_seeds": seeds, "per_seed": {str(s): {"avg_max_reward": by_seed[s]["avg_max_reward"],
                                                        "pc_success": by_seed[s]["pc_success"]} for s in seeds},
            "avg_max_reward": reward, "avg_max_reward_ci95": reward_ci, "pc_success": success,
            "pc_success_ci95": success_ci, "n_episodes": len(rewards)}  # fmt: skip


def pooled_difference(a: dict[int, dict], b: dict[int, dict]) -> dict | None:
    """a - b paired by episode and training seed over the seeds both runs have (None if they share none):
    pooled mean and paired t 95 % interval of max_reward and success (points), and the per-seed mean differences."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        return None
    per = {s: np.asarray(a[s]["max_rewards"], float) - np.asarray(b[s]["max_rewards"], float) for s in seeds}
    succ = [100 * (np.asarray(a[s]["successes"], float) - np.asarray(b[s]["successes"], float)) for s in seeds]
    diff, ci = mean_ci95(np.concatenate(list(per.values())))
    sdiff, sci = mean_ci95(np.concatenate(succ))
    return {"train_seeds": seeds, "diff": diff, "ci95": ci, "success_diff": sdiff, "success_ci95": sci,
            "per_seed_diff": {str(s): float(d.mean()) for s, d in per.items()},
            "n_pairs": int(sum(len(d) for d in per.values()))}  # fmt: skip


def verdict(diff: float, ci: list[float], target: float | None) -> str:
    """ "met" when the pooled difference reaches `target` and the paired 95 % interval lies above 0; otherwise why
    not. No target (None): only the sign is read, as `results.sign_verdict` words it."""
    if target is None:
        return sign_verdict(ci)
    if ci[1] < 0:
        return "missed: a is worse"
    if ci[0] <= 0:
        return "missed: within the interval"
    if diff < target:
        return f"missed: above 0 but below the target +{target:.2f}"
    return "met"
