"""``lerobot-contrastive-annotate``: consensus-label a Push-T LeRobotDataset into a new dataset.

Example (the defaults: the center / scale of the top cluster of scores, k = 3, lower outliers bad)::

    lerobot-contrastive-annotate --repo_id=local/pusht --root=data/pusht \
        --new_repo_id=local/pusht_annotated --new_root=data/pusht_annotated

The old label defaults (the paper's mu / sigma with k = 1.6, whole-trajectory consensus with twins):
``--statistic=mean_std --k=1.6 --tail=1.0 --exclude_same_start=false``.

Segment labels (``--segments=true``): within each bad demonstration only its departure from the good ones (from
``--segment_margin`` frames before its most surprising stretch of actions to its end) is labelled bad in
``quality.label``, the frames before it good.
"""

import logging
from dataclasses import dataclass

from lerobot.configs import parser

from lerobot_contrastive.annotation.annotate import MODES, annotate_dataset, train_episodes_flag
from lerobot_contrastive.annotation.consensus import DEFAULT_LENGTH, DEFAULT_NEIGHBORS, DEFAULT_TAIL
from lerobot_contrastive.annotation.scoring import DEFAULT_K, FRAMES, RULES, STATISTICS
from lerobot_contrastive.annotation.segments import DEFAULT_MARGIN, DEFAULT_OFFSET
from lerobot_contrastive.flags import check, check_choice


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
    # Binary rule: lower_outliers (good iff value >= center - k scale) | paper_upper (value > center + k scale).
    rule: str = "lower_outliers"
    # Center and scale of the rule: top_cluster (the cluster at the top of the values: 3-scale-clipped mean / std
    # iterated from the top 5 percent; no good majority needed) | clipped (the same from the median / MAD of all) |
    # median_mad | mixture (higher component of a 2-Gaussian mixture) | mean_std (the paper's mu / sigma).
    # null: top_cluster with --mode=score, clipped with --mode=consensus|combined.
    statistic: str | None = None
    # Number of scales of the threshold (> 0).
    k: float = DEFAULT_K
    # Frame scored per demonstration: last | best.
    frame: str = "last"
    # Trajectory consensus: nearest neighbours, resampled time points per trajectory, the compared fraction
    # of each trajectory (its end; 1.0 = whole), and whether neighbours from the same start state are skipped.
    n_neighbors: int = DEFAULT_NEIGHBORS
    length: int = DEFAULT_LENGTH
    tail: float = DEFAULT_TAIL
    exclude_same_start: bool = True
    # Datasets without block pose (the hub's lerobot/pusht, lerobot/pusht_image): fit it to the frames
    # (gym-pusht's renderer; ~2-3 s per episode on CPU) instead of scoring coverage from next.reward alone.
    pose_from_images: bool = False
    # Segment labels: in a bad demonstration only the frames from its departure on are bad (quality.label 0), its
    # frames before stay good; the departure is its stretch of actions with the largest sum of (surprise of the
    # action jerk among good demonstrations' frames, nats, minus --segment_offset), widened by --segment_margin
    # frames before (14: the policy's action chunk reaches 14 frames ahead).
    segments: bool = False
    segment_offset: float = DEFAULT_OFFSET
    segment_margin: int = DEFAULT_MARGIN

    def __post_init__(self) -> None:
        check_choice("mode", self.mode, MODES)
        check_choice("rule", self.rule, RULES)
        if self.statistic is not None:
            check_choice("statistic", self.statistic, STATISTICS)
        check_choice("frame", self.frame, FRAMES)
        check("k", self.k, self.k > 0, "a number > 0")
        check("tail", self.tail, 0 < self.tail <= 1, "a number in (0, 1]")
        check("n_neighbors", self.n_neighbors, self.n_neighbors >= 1, "an integer >= 1")
        check("length", self.length, self.length >= 2, "an integer >= 2")
        check("segment_offset", self.segment_offset, self.segment_offset >= 0, "a number of nats >= 0")
        check("segment_margin", self.segment_margin, self.segment_margin >= 0, "an integer number of frames >= 0")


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
        statistic=cfg.statistic,
        tail=cfg.tail,
        exclude_same_start=cfg.exclude_same_start,
        pose_from_images=cfg.pose_from_images,
        segments=cfg.segments,
        segment_offset=cfg.segment_offset,
        segment_margin=cfg.segment_margin,
    )
    print(result.summary)
    print(f"annotated dataset: {result.root} ({result.repo_id}); reports in {result.root / 'meta/quality'}")
    print(f"train on the good demonstrations only: {train_episodes_flag(result.good_episodes)}")


def main() -> None:
    logging.basicConfig(level=logging.INFO)
    annotate()


if __name__ == "__main__":
    main()
