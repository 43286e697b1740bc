"""Does a label-conditioned policy use its label? Chunks sampled under the "good" and the "bad" condition, same noise.

For each checkpoint (a teacher or a one-step student of a quality-conditioned recipe), `--frames` frames of the
training dataset's good-labelled demos and as many of its bad-labelled ones are loaded as lerobot-train loads them,
and for each frame the policy samples one chunk under quality 1 ("good", what inference uses) and one under
quality 0 ("bad") from the same initial noise, plus a second "good" chunk from other noise. Per frame, root mean
square over the chunk's valid steps, in normalised action units ([-1, 1]; Push-T: 1 unit ~ 256 px):

  label effect   good - bad chunk, same noise (0: the label is ignored);
  noise spread   good - good chunk, other noise (the sampling spread the label effect is measured against);
  to demo        each chunk - the frame's demonstrated chunk: a label that is used puts the "bad" chunk nearer
                 the demo on bad frames and the "good" one nearer on good frames.

    .venv/bin/python benchmarks/label_effect.py --dataset_root=outputs/cmp_cpu_d/dev/data/scarce_ou_k10_annotated \
        --checkpoint d_k10_binary=outputs/cmp_cpu_d/dev/runs/d_k10_binary_s1000

A run folder (`runs/<run>`) stands for its teacher and its student. Writes benchmarks/results/label_effect.{json,md}.
"""

import argparse
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_pre_post_processors
from torch.utils.data import default_collate
from tqdm import tqdm

from lerobot_contrastive.annotation.labels import GOOD_THRESHOLD
from lerobot_contrastive.data.parquet_columns import read_columns
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy
from lerobot_contrastive_harness.experiments.results import write_json
from lerobot_contrastive_harness.run_info import machine_info

RESULTS = Path(__file__).parent / "results"


def checkpoints(name: str, path: Path) -> list[tuple[str, Path]]:
    """(label, pretrained_model folder) of a run folder's teacher and student, or of one checkpoint folder."""
    if (path / "config.json").exists():
        return [(name, path)]
    found = [(f"{name} {stage}", path / stage / "checkpoints" / "last" / "pretrained_model")
             for stage in ("teacher", "distill")]  # fmt: skip
    return [(n, p) for n, p in found if (p / "config.json").exists()]


def frames(root: Path, per_class: int, seed: int) -> tuple[list[int], np.ndarray]:
    """`per_class` random good-labelled and as many bad-labelled frame positions, and their labels (1 good)."""
    columns = read_columns(root, ["index", "quality.label"])
    good = columns["quality.label"].reshape(-1) >= GOOD_THRESHOLD
    rng = np.random.default_rng(seed)
    picks = [rng.choice(np.flatnonzero(g), min(per_class, int(g.sum())), replace=False) for g in (good, ~good)]
    positions = np.concatenate(picks)
    return positions.tolist(), good[positions].astype(int)


def rms(diff: torch.Tensor, valid: torch.Tensor) -> np.ndarray:
    """Per frame RMS of (F, H, A) over its valid steps (F, H)."""
    squares = (diff.pow(2).mean(-1) * valid).sum(-1) / valid.sum(-1).clamp_min(1)
    return squares.sqrt().numpy()


@torch.no_grad()
def measure(checkpoint: Path, repo_id: str, root: Path, positions: list[int], seed: int) -> dict:
    policy = ContrastiveConsistencyPolicy.from_pretrained(checkpoint)
    policy.eval()
    config = policy.config
    if not config.uses_quality_condition:
        return {"label_conditioned": False}
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    dataset = LeRobotDataset(repo_id, root=root, delta_timestamps=resolve_delta_timestamps(config, meta))
    preprocessor, _ = make_pre_post_processors(config, pretrained_path=str(checkpoint))
    # Without `index` the dataset-bound steps (labels, negatives, good-frame batches) pass the batch unchanged.
    batch = {k: v for k, v in default_collate([dataset[p] for p in positions]).items() if k != "index"}
    batch = preprocessor(batch)
    obs = policy.model.observation(batch, inference=True)
    valid = (~batch["action_is_pad"]).float()

    def sample(quality: float, noise_seed: int) -> torch.Tensor:
        torch.manual_seed(noise_seed)
        return policy.model.sample_chunks(obs, 1, quality)[:, 0].clamp(-1, 1)

    good, bad, good_other = sample(1.0, seed), sample(0.0, seed), sample(1.0, seed + 1)
    demo = batch["action"]
    return {"label_conditioned": True, "stage": config.stage,
            "label_effect": rms(good - bad, valid), "noise_spread": rms(good - good_other, valid),
            "good_to_demo": rms(good - demo, valid), "bad_to_demo": rms(bad - demo, valid)}  # fmt: skip


def summarise(m: dict, labels: np.ndarray) -> dict:
    """Medians per frame class (good / bad-labelled frames) and the ratio label effect / noise spread."""
    if not m["label_conditioned"]:
        return m
    out = {"label_conditioned": True, "stage": m["stage"]}
    for cls, mask in (("good_frames", labels == 1), ("bad_frames", labels == 0)):
        cell = {k: float(np.median(m[k][mask])) for k in ("label_effect", "noise_spread", "good_to_demo",
                                                          "bad_to_demo")}  # fmt: skip
        cell["effect_over_spread"] = cell["label_effect"] / max(cell["noise_spread"], 1e-9)
        cell["bad_nearer_demo_share"] = float(np.mean(m["bad_to_demo"][mask] < m["good_to_demo"][mask]))
        cell["frames"] = int(mask.sum())
        out[cls] = cell
    return out


def markdown(report: dict) -> str:
    lines = ["# Label effect: chunks sampled under the good and the bad condition, same noise", "",
             f"Dataset `{report['dataset']}`, {report['frames_per_class']} good- and as many bad-labelled frames "
             f"(seed {report['seed']}). Medians per frame of the RMS over the chunk, normalised action units.", "",
             "| checkpoint | frames | label effect | noise spread | effect / spread | good chunk to demo | "
             "bad chunk to demo | bad chunk nearer the demo |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, r in report["checkpoints"].items():
        if not r["label_conditioned"]:
            lines.append(f"| {name} | - | not label-conditioned | | | | | |")
            continue
        for cls in ("good_frames", "bad_frames"):
            c = r[cls]
            lines.append(f"| {name} | {cls.replace('_', ' ')} | {c['label_effect']:.4f} | {c['noise_spread']:.4f} | "
                         f"{c['effect_over_spread']:.2f} | {c['good_to_demo']:.4f} | {c['bad_to_demo']:.4f} | "
                         f"{100 * c['bad_nearer_demo_share']:.0f} % |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset_root", type=Path, required=True)
    parser.add_argument("--repo_id", default=None, help="the dataset's repo id (default: from its meta/info.json)")
    parser.add_argument("--checkpoint", action="append", required=True, metavar="NAME=PATH",
                        help="a run folder (teacher and distill) or a pretrained_model folder; repeatable")
    parser.add_argument("--frames", type=int, default=256, help="frames per label class")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "label_effect")
    args = parser.parse_args()
    repo_id = args.repo_id or f"local/{args.dataset_root.name}"
    positions, labels = frames(args.dataset_root, args.frames, args.seed)
    named = [c for spec in args.checkpoint for c in checkpoints(*spec.split("=", 1)[0:1], Path(spec.split("=", 1)[1]))]
    if not named:
        parser.error("no checkpoint found under the given paths")
    results = {}
    for name, path in tqdm(named, desc="checkpoints"):
        results[name] = summarise(measure(path, repo_id, args.dataset_root, positions, args.seed), labels)
    report = {**machine_info(), "dataset": str(args.dataset_root), "frames_per_class": args.frames, "seed": args.seed,
              "checkpoints": results}  # fmt: skip
    write_json(args.out.with_suffix(".json"), report)
    args.out.with_suffix(".md").write_text(markdown(report))
    print(markdown(report))


if __name__ == "__main__":
    main()
