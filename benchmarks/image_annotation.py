"""What annotating an image dataset (lerobot/pusht schema: no block pose) loses, on the 206 real demos.

The hub's lerobot/pusht and lerobot/pusht_image hold no block pose (no `observation.environment_state`, no
`simulator.state`), so `lerobot-contrastive-annotate` scores them from `next.reward` alone: the last frame's
reward is its own coverage / 0.95 clipped at 1, so coverage below the success threshold is exact, the
alignment term is unknown (counted as perfect) and the trajectory consensus embeds the agent path only.
This script annotates the same demonstrations both ways (`annotate_frames`, default rule and k, every mode)
and reports how many labels agree.

Run: ``.venv/bin/python benchmarks/image_annotation.py`` (needs ../shared/data/pusht). Writes
``image_annotation.json`` and ``image_annotation.md`` in ``--out``.
"""

import argparse
import warnings
from pathlib import Path

import numpy as np

from lerobot_contrastive.annotation.annotate import AGENT, MODES, annotate_frames
from lerobot_contrastive.annotation.pusht import goal_coverage, reward_from_coverage
from lerobot_contrastive.annotation.scoring import REWARD, SIM_STATE
from lerobot_contrastive.benchmarking import markdown_table, write_results
from lerobot_contrastive.data.zarr_import import read_zarr_episodes

OUT = Path(__file__).resolve().parent / "results"
ZARR = Path(__file__).resolve().parents[2] / "shared" / "data" / "pusht" / "pusht_cchi_v7_replay.zarr"


def frames_both_ways(zarr_path: Path) -> tuple[dict, dict]:
    """Per-frame columns with the exact block pose, and with only what the image schemas hold."""
    episodes = read_zarr_episodes(zarr_path)
    index = np.concatenate([np.full(len(ep.states), i) for i, ep in enumerate(episodes)])
    states = np.concatenate([ep.states for ep in episodes]).astype(np.float64)
    rewards = []
    for ep in episodes:  # as the importer: the reward of the next frame, the last frame its own
        coverage = goal_coverage(ep.states[:, 2:])
        rewards.append(reward_from_coverage(coverage[np.minimum(np.arange(len(coverage)) + 1, len(coverage) - 1)]))
    common = {"episode_index": index, AGENT: states[:, :2]}
    return {**common, SIM_STATE: states}, {**common, REWARD: np.concatenate(rewards)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--zarr", type=Path, default=ZARR)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    exact, image = frames_both_ways(args.zarr)
    rows, payload = [], {}
    for mode in MODES:
        full, _ = annotate_frames(exact, mode=mode)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the "alignment is unavailable" warning: the point of the comparison
            reward_only, _ = annotate_frames(image, mode=mode)
        same = int((full["label"] == reward_only["label"]).sum())
        coverage_error = float(np.abs(full["coverage"] - reward_only["coverage"]).max())
        rank = float(np.corrcoef(full["value"].rank(), reward_only["value"].rank())[0, 1])
        payload[mode] = {"episodes": len(full), "labels_agree": same, "bad_exact": int((full["label"] == 0).sum()),
                         "bad_reward_only": int((reward_only["label"] == 0).sum()),
                         "max_coverage_error": coverage_error, "value_rank_correlation": rank}  # fmt: skip
        p = payload[mode]
        rows.append([mode, f"{same} / {len(full)}", p["bad_exact"], p["bad_reward_only"], f"{coverage_error:.1e}",
                     f"{rank:.3f}"])  # fmt: skip
    body = markdown_table(
        ["mode", "labels agree", "bad (exact pose)", "bad (next.reward only)", "max coverage error",
         "rank correlation of the labelled value"], rows,
    )  # fmt: skip
    note = ("Default rule lower_outliers, k = 1.6, last frame. Exact: `simulator.state` (the keypoints schema); "
            "next.reward only: what the hub's image schemas hold.")  # fmt: skip
    write_results(args.out, "image_annotation", {"results": payload}, "Annotating without the block pose", body, note)
    print(body)


if __name__ == "__main__":
    main()
