"""`lerobot-contrastive-import`: Diffusion Policy Push-T zarr -> LeRobotDataset v3.0.

Example:
    lerobot-contrastive-import --zarr_path=../shared/data/pusht/pusht_cchi_v7_replay.zarr \\
        --repo_id=local/pusht_keypoints --root=outputs/pusht_keypoints --episodes='[0,1,2]'
    lerobot-contrastive-import --zarr_path=... --repo_id=local/pusht_image --root=outputs/pusht_image --images=true
    lerobot-contrastive-import --zarr_path=... --repo_id=local/pusht --root=outputs/pusht --images=true --video=true
"""

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from lerobot.configs import parser

from lerobot_contrastive.data.zarr_import import import_zarr
from lerobot_contrastive.flags import check


@dataclass
class ImportZarrConfig:
    # Diffusion Policy replay zarr (v2 store) with data/state, data/action, meta/episode_ends (and data/img).
    zarr_path: Path
    # Dataset id, e.g. "local/pusht_keypoints" (also the Hub repo for --push_to_hub).
    repo_id: str
    # Output folder; must not exist yet (defaults to $HF_LEROBOT_HOME/<repo_id> when omitted).
    root: Path | None = None
    # Zarr episode indices to import, e.g. '[0,1,2]'; all when omitted.
    episodes: list[int] | None = None
    # Store the 96x96 RGB frames as `observation.image` in the hub's `lerobot/pusht_image` schema (observation.image,
    # observation.state, action, next.*; no block pose: no environment_state, no simulator.state).
    images: bool = False
    # With --images=true: store the frames as AV1 video, the hub's `lerobot/pusht` schema.
    video: bool = False
    # Upload with LeRobotDataset.push_to_hub once written.
    push_to_hub: bool = False

    def __post_init__(self) -> None:
        check("episodes", self.episodes, self.episodes is None or min(self.episodes, default=0) >= 0,
              "a list of episode indices >= 0")  # fmt: skip


def default_root(repo_id: str) -> Path:
    """LeRobot's default local folder for `repo_id`."""
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return HF_LEROBOT_HOME / repo_id


@parser.wrap()
def main(cfg: ImportZarrConfig) -> None:
    logging.basicConfig(level=logging.INFO)
    root = cfg.root or default_root(cfg.repo_id)
    start = time.perf_counter()
    if cfg.video and not cfg.images:
        raise ValueError("--video=true stores the camera frames: it needs --images=true")
    schema = ("video" if cfg.video else "image") if cfg.images else "keypoints"
    ds = import_zarr(cfg.zarr_path, cfg.repo_id, root, cfg.episodes, schema, cfg.push_to_hub)
    logging.info(
        "wrote %d episodes / %d frames to %s in %.1f s",
        ds.num_episodes,
        ds.num_frames,
        root,
        time.perf_counter() - start,
    )


if __name__ == "__main__":
    main()
