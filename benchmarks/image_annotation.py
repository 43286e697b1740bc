"""What annotating an image dataset (lerobot/pusht schema: no block pose) loses, on the 206 real demos.

The hub's lerobot/pusht and lerobot/pusht_image hold no block pose (no `observation.environment_state`, no
`simulator.state`), so `lerobot-contrastive-annotate` scores them from `next.reward` alone: the last frame's
reward is its own coverage / 0.95 clipped at 1, so coverage below the success threshold is exact, the
alignment term is unknown (counted as perfect) and the trajectory consensus embeds the agent path only.
`--pose_from_images=true` instead fits the block pose to the frames (`annotation/pose_from_image.py`: gym-pusht's
renderer fitted to each episode's first frame, the actions replayed, the last frame refitted). This script
annotates the same demonstrations the three ways (`annotate_frames`, default rule and k, every mode), reports
how many labels agree with the exact pose, and the fitted last-frame pose errors.

Run: ``.venv/bin/python benchmarks/image_annotation.py`` (needs ../shared/data/pusht). Writes
``image_annotation.json`` and ``image_annotation.md`` in ``--out``.
"""

import argparse
import time
import warnings
from pathlib import Path

import numpy as np

from lerobot_contrastive.annotation.annotate import AGENT, MODES, annotate_frames
from lerobot_contrastive.annotation.pose_from_image import episode_states
from lerobot_contrastive.pusht import goal_coverage, make_env, reward_from_coverage
from lerobot_contrastive.annotation.scoring import REWARD, SIM_STATE
from lerobot_contrastive_harness.benchmarking.results import markdown_table, write_results
from lerobot_contrastive.data.zarr_import import read_zarr_episodes

OUT = Path(__file__).resolve().parent / "results"
ZARR = Path(__file__).resolve().parents[2] / "shared" / "data" / "pusht" / "pusht_cchi_v7_replay.zarr"


def frames_three_ways(zarr_path: Path) -> tuple[dict, dict, dict, float]:
    """Per-frame columns with the exact block pose, with only what the image schemas hold, and with the pose
    fitted to the frames; and the seconds the fit took."""
    episodes = read_zarr_episodes(zarr_path, images=True)
    index = np.concatenate([np.full(len(ep.states), i) for i, ep in enumerate(episodes)])
    states = np.concatenate([ep.states for ep in episodes]).astype(np.float64)
    rewards = []
    for ep in episodes:  # as the importer: the reward of the next frame, the last frame its own
        coverage = goal_coverage(ep.states[:, 2:])
        rewards.append(reward_from_coverage(coverage[np.minimum(np.arange(len(coverage)) + 1, len(coverage) - 1)]))
    common = {"episode_index": index, AGENT: states[:, :2]}
    env, start = make_env(), time.perf_counter()
    fitted = [episode_states(ep.images[0], ep.images[-1], ep.states[:, :2], ep.actions, env) for ep in episodes]
    seconds = time.perf_counter() - start
    fit = {**common, SIM_STATE: np.concatenate(fitted)}
    return {**common, SIM_STATE: states}, {**common, REWARD: np.concatenate(rewards)}, fit, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--zarr", type=Path, default=ZARR)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    exact, image, fit, seconds = frames_three_ways(args.zarr)
    ends = np.flatnonzero(np.diff(exact["episode_index"], append=-1))
    position_px = np.linalg.norm(fit[SIM_STATE][ends, 2:4] - exact[SIM_STATE][ends, 2:4], axis=1)
    turn = fit[SIM_STATE][ends, 4] - exact[SIM_STATE][ends, 4]
    angle_deg = np.degrees(np.abs(np.arctan2(np.sin(turn), np.cos(turn))))
    pose = {"fit_seconds": seconds, "last_frame_position_error_px": {"median": float(np.median(position_px)),
            "max": float(position_px.max())}, "last_frame_angle_error_deg": {"median": float(np.median(angle_deg)),
            "max": float(angle_deg.max())}, "last_frames_angle_error_over_1_deg": int((angle_deg > 1).sum()),
            "last_frames_position_error_over_2_px": int((position_px > 2).sum())}  # fmt: skip
    rows, payload = [], {"pose_fit": pose}
    for mode in MODES:
        full, _ = annotate_frames(exact, mode=mode)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the "alignment is unavailable" warning: the point of the comparison
            others = {"reward": annotate_frames(image, mode=mode)[0], "fit": annotate_frames(fit, mode=mode)[0]}
        p = payload[mode] = {"episodes": len(full), "bad_exact": int((full["label"] == 0).sum())}
        for name, table in others.items():
            p[f"labels_agree_{name}"] = int((full["label"] == table["label"]).sum())
            p[f"bad_{name}"] = int((table["label"] == 0).sum())
            p[f"max_coverage_error_{name}"] = float(np.abs(full["coverage"] - table["coverage"]).max())
            p[f"value_rank_correlation_{name}"] = float(np.corrcoef(full["value"].rank(), table["value"].rank())[0, 1])
        rows.append([mode, p["bad_exact"], *(f"{p[f'labels_agree_{n}']} / {len(full)} ({p[f'bad_{n}']} bad, rank "
                     f"{p[f'value_rank_correlation_{n}']:.3f})" for n in others)])  # fmt: skip
    body = markdown_table(
        ["mode", "bad (exact pose)", "next.reward only: labels agree", "pose fitted to the frames: labels agree"],
        rows,
    ) + (
        f"\nPose fit, last frames of the {len(ends)} demos: position error median {pose['last_frame_position_error_px']['median']:.2f} px "
        f"(max {pose['last_frame_position_error_px']['max']:.2f}), angle error median "
        f"{pose['last_frame_angle_error_deg']['median']:.2f} deg (max {pose['last_frame_angle_error_deg']['max']:.2f}); "
        f"{pose['last_frames_angle_error_over_1_deg']} demos off by more than 1 deg, "
        f"{pose['last_frames_position_error_over_2_px']} by more than 2 px; "
        f"{seconds / len(ends):.1f} s per demo on this CPU. Coverage error, max: next.reward "
        f"{max(payload[m]['max_coverage_error_reward'] for m in MODES):.1e}, fit "
        f"{max(payload[m]['max_coverage_error_fit'] for m in MODES):.1e}.\n"
    )  # fmt: skip
    note = ("Default rule lower_outliers, k = 1.6, last frame. Exact: `simulator.state` (the keypoints schema); "
            "next.reward only: what the hub's image schemas hold.")  # fmt: skip
    write_results(args.out, "image_annotation", {"results": payload}, "Annotating without the block pose", body, note)
    print(body)


if __name__ == "__main__":
    main()
