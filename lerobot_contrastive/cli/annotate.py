"""``lerobot-contrastive-annotate``: consensus-label a Push-T LeRobotDataset into a new dataset.

Example::

    lerobot-contrastive-annotate --repo_id=local/pusht --root=data/pusht \
        --new_repo_id=local/pusht_annotated --new_root=data/pusht_annotated --mode=score --k=1.6
"""

import logging
from dataclasses import dataclass

from lerobot.configs import parser

from lerobot_contrastive.annotation.annotate import MODES, annotate_dataset, train_episodes_flag
from lerobot_contrastive.annotation.consensus import DEFAULT_LENGTH, DEFAULT_NEIGHBORS
from lerobot_contrastive.annotation.scoring import DEFAULT_K, FRAMES, RULES


@dataclass
class AnnotateConfig:
    # Input dataset identifier.
    repo_id: str
    # Root directory of the input dataset. Defaults to $HF_LEROBOT_HOME/repo_id.
    root: str | None = None
    # Annotated dataset identifier. Defaults to <repo_id>_annotated. Never the input (no in-place edits).
    new_repo_id: str | None = None
    # Root directory of the annotated dataset (must not exist). Defaults to $HF_LEROBOT_HOME/new_repo_id.
    new_root: str | None = None
    # Upload the annotated dataset to the Hugging Face hub.
    push_to_hub: bool = False
    # Labelling mode: score | consensus | combined.
    mode: str = "score"
    # Binary rule: lower_outliers (good iff value >= mu - k sigma) | paper_upper (value > mu + k sigma).
    rule: str = "lower_outliers"
    # Number of standard deviations of the threshold (> 0).
    k: float = DEFAULT_K
    # Frame scored per demonstration: last | best.
    frame: str = "last"
    # Trajectory consensus: nearest neighbours and resampled time points per trajectory.
    n_neighbors: int = DEFAULT_NEIGHBORS
    length: int = DEFAULT_LENGTH
    # Datasets without block pose (the hub's lerobot/pusht, lerobot/pusht_image): fit it to the frames
    # (gym-pusht's renderer; ~2-3 s per episode on CPU) instead of scoring coverage from next.reward alone.
    pose_from_images: bool = False

    def __post_init__(self) -> None:
        for name, value, allowed in (
            ("mode", self.mode, MODES),
            ("rule", self.rule, RULES),
            ("frame", self.frame, FRAMES),
        ):
            if value not in allowed:
                raise ValueError(f"--{name} must be one of {allowed}, got {value!r}")
        if not self.k > 0:
            raise ValueError(f"--k must be > 0, got {self.k}")


@parser.wrap()
def annotate(cfg: AnnotateConfig) -> None:
    result = annotate_dataset(
        repo_id=cfg.repo_id,
        root=cfg.root,
        new_repo_id=cfg.new_repo_id,
        new_root=cfg.new_root,
        mode=cfg.mode,
        rule=cfg.rule,
        k=cfg.k,
        frame=cfg.frame,
        n_neighbors=cfg.n_neighbors,
        length=cfg.length,
        push_to_hub=cfg.push_to_hub,
        pose_from_images=cfg.pose_from_images,
    )
    print(result.summary)
    print(f"annotated dataset: {result.root} ({result.repo_id}); reports in {result.root / 'meta/quality'}")
    print(f"train on the good demonstrations only: {train_episodes_flag(result.good_episodes)}")


def main() -> None:
    logging.basicConfig(level=logging.INFO)
    annotate()


if __name__ == "__main__":
    main()
