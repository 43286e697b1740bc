"""`lerobot-contrastive-corrupt`: a NEW Push-T dataset with temporally correlated action noise (paper 3.4).

Input is a Push-T LeRobotDataset (`--repo_id`/`--root`) or the Diffusion Policy zarr (`--zarr_path`).
Corrupted episodes are re-simulated in gym-pusht; the output carries per-frame `quality.corrupted` (ground truth:
1 on the frames the noise was added to and on the later ones whose re-simulated agent or block departs from the
original by more than `--departure_px`, 0 elsewhere) and `meta/corruption.json` (the settings; per episode its
flag, noise window and number of marked frames).

Example:
    lerobot-contrastive-corrupt --root=outputs/pusht_keypoints --repo_id=local/pusht_keypoints \\
        --new_repo_id=local/pusht_noisy --new_root=outputs/pusht_noisy --p=0.3 --seed=0 --kind=ou

Demos that are good until they go wrong (noise in one 30-step window of each; the frames before it stay intact):
    ... --keep_intact=20 --kind=bias --window=30
"""

import logging
from dataclasses import asdict, dataclass
from pathlib import Path

from lerobot.configs import parser

from lerobot_contrastive.annotation.corruption import DEPARTURE_PX, corrupt
from lerobot_contrastive.annotation.noise import NOISE_KINDS
from lerobot_contrastive.cli.import_zarr import default_root
from lerobot_contrastive.data.zarr_import import read_dataset_episodes, read_zarr_episodes, write_pusht_dataset
from lerobot_contrastive.flags import check, check_choice

CORRUPTION_JSON = "corruption.json"


@dataclass
class CorruptConfig:
    # Id of the output dataset.
    new_repo_id: str
    # Output folder; must not exist (defaults to $HF_LEROBOT_HOME/<new_repo_id>).
    new_root: Path | None = None
    # Input LeRobotDataset id (with --root), used when --zarr_path is not given.
    repo_id: str | None = None
    # Input LeRobotDataset folder (defaults to $HF_LEROBOT_HOME/<repo_id>).
    root: Path | None = None
    # Alternative input: Diffusion Policy replay zarr.
    zarr_path: Path | None = None
    # Zarr episode indices to read ('[0,1,2]'); all when omitted (zarr input only).
    episodes: list[int] | None = None
    # Probability that an episode is corrupted, in [0, 1]; null (the default) means 0.3 unless --keep_intact is
    # given.
    p: float | None = None
    # Exactly this many episodes, drawn by --seed, stay intact and every other one is corrupted (few good demos
    # among many bad ones); an integer in [0, number of episodes]. Excludes --p.
    keep_intact: int | None = None
    # Seed of the corruption draws (which episodes, and their noise).
    seed: int = 0
    # "ou" (Ornstein-Uhlenbeck) or "bias" (random offset held for `duration` steps).
    kind: str = "ou"
    # OU stationary std (px) and per-step mean reversion.
    sigma: float = 20.0
    theta: float = 0.15
    # Held-bias offset length (px) and hold time (steps at 10 Hz).
    magnitude: float = 25.0
    duration: int = 10
    # Noise in one window of this many steps per corrupted episode, its start drawn by --seed (the frames before it
    # stay intact); null: the whole episode.
    window: int | None = None
    # A frame after the noise counts as corrupted when its re-simulated agent or block (any keypoint) is farther
    # than this from the original (px).
    departure_px: float = DEPARTURE_PX
    # Upload the new dataset with LeRobotDataset.push_to_hub.
    push_to_hub: bool = False

    def __post_init__(self) -> None:
        check("repo_id", self.repo_id, self.repo_id is not None or self.zarr_path is not None,
              "a LeRobotDataset id (with --root), or give --zarr_path instead")  # fmt: skip
        check("p", self.p, self.p is None or self.keep_intact is None,
              "null with --keep_intact (give one of them: a probability, or the number of intact episodes)")  # fmt: skip
        if self.p is None and self.keep_intact is None:
            self.p = 0.3
        check("p", self.p, self.p is None or 0 <= self.p <= 1, "a probability in [0, 1]")
        check("keep_intact", self.keep_intact, self.keep_intact is None or self.keep_intact >= 0,
              "an integer >= 0 (episodes that stay intact)")  # fmt: skip
        check_choice("kind", self.kind, NOISE_KINDS)
        check("sigma", self.sigma, self.sigma >= 0, "a number of px >= 0")
        check("theta", self.theta, 0 < self.theta <= 1, "a mean reversion per step in (0, 1]")
        check("magnitude", self.magnitude, self.magnitude >= 0, "a number of px >= 0")
        check("duration", self.duration, self.duration >= 1, "an integer number of steps >= 1")
        check("window", self.window, self.window is None or self.window >= 1,
              "an integer number of steps >= 1, or null (the whole episode)")  # fmt: skip
        check("departure_px", self.departure_px, self.departure_px >= 0, "a number of px >= 0")
        check("episodes", self.episodes, self.episodes is None or min(self.episodes, default=0) >= 0,
              "a list of episode indices >= 0")  # fmt: skip


@parser.wrap()
def main(cfg: CorruptConfig) -> None:
    logging.basicConfig(level=logging.INFO)
    if cfg.zarr_path is not None:
        episodes = read_zarr_episodes(cfg.zarr_path, cfg.episodes)
    else:
        episodes = read_dataset_episodes(cfg.root or default_root(cfg.repo_id), cfg.repo_id)
    if cfg.keep_intact is not None and cfg.keep_intact > len(episodes):
        raise ValueError(f"--keep_intact={cfg.keep_intact} is more than the {len(episodes)} episodes of the input")
    result = corrupt(episodes, cfg.p, cfg.seed, cfg.kind, cfg.sigma, cfg.theta, cfg.magnitude, cfg.duration,
                     cfg.keep_intact, cfg.window, cfg.departure_px)  # fmt: skip
    report = {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
        "episodes": [
            {"episode_index": i, "corrupted": bool(c), "window": None if w is None else list(w),
             "corrupted_frames": int(f.sum())}
            for i, (c, w, f) in enumerate(zip(result.corrupted, result.windows, result.frames, strict=True))
        ],
    }  # fmt: skip
    flags = [f[:, None] for f in result.frames]
    new_root = cfg.new_root or default_root(cfg.new_repo_id)
    write_pusht_dataset(
        result.episodes,
        cfg.new_repo_id,
        new_root,
        push_to_hub=cfg.push_to_hub,
        extra_frame_features={"quality.corrupted": flags},
        meta_json={CORRUPTION_JSON: report},
    )
    logging.info("corrupted %d of %d episodes (%d frames marked) -> %s", int(result.corrupted.sum()),
                 len(result.corrupted), sum(int(f.sum()) for f in result.frames), new_root)  # fmt: skip


if __name__ == "__main__":
    main()
