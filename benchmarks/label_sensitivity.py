"""Does a label-conditioned policy listen to its label? Good- against bad-conditioned chunks from the same noise.

    .venv/bin/python benchmarks/label_sensitivity.py --policy_path <run>/checkpoints/last/pretrained_model [...] \\
        --dataset_root=<annotated dataset> --dataset_repo_id=<its id> [--frames 256] [--draws 4] [--name NAME]

For `frames` observations drawn evenly from the dataset (the policy's preprocessor normalises them), each with
`draws` noise draws: the chunk decoded under the "good" condition and under the "bad" one from the SAME noise
(one-step student: its one pass; teacher: its Heun sampler, guidance included), in normalised action units.
Reports the median over observations of |good - bad| (RMS over the chunk) beside the spread of the sampler itself,
|good(noise 1) - good(noise 2)|; their ratio near 0 means the label is ignored (the conditioning carries nothing),
near or above 1 that it moves the chunk as much as the sampling noise does. Writes `label_sensitivity.json` beside
each checkpoint, or with `--name` one row per checkpoint into `benchmarks/results/<name>.{json,md}`.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import lerobot_contrastive.plugin  # noqa: E402,F401  (registers the policy and the processor steps)
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata  # noqa: E402
from lerobot.policies.factory import make_pre_post_processors  # noqa: E402

from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy  # noqa: E402
from lerobot_contrastive_harness.benchmarking.results import markdown_table, write_results  # noqa: E402
from lerobot_contrastive_harness.run_info import machine_info  # noqa: E402


def chunks(model, obs: torch.Tensor, quality: float, seed: int) -> torch.Tensor:
    """(B, H, A) chunks under `quality`, the noise fixed by `seed`."""
    torch.manual_seed(seed)
    return model.sample_chunks(obs, 1, quality)[:, 0]


def rms(a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
    return (a - b).pow(2).mean(dim=(1, 2)).sqrt().numpy()


@torch.no_grad()
def sensitivity(policy: ContrastiveConsistencyPolicy, batches, draws: int) -> dict:
    """Per observation (pooled over draws): |good - bad| and |good(seed) - good(seed + 1)|, RMS over the chunk."""
    model = policy.model
    if not policy.config.uses_quality_condition:
        raise ValueError(
            f"{policy.config.type} was trained without quality conditioning (contrastive.mode="
            f"{policy.config.contrastive.mode}, label_conditioning={policy.config.contrastive.label_conditioning}): "
            "there is no label to listen to"
        )
    label_gap, spread = [], []
    for batch in batches:
        obs = model.observation(batch, inference=True)
        for d in range(draws):
            good = chunks(model, obs, 1.0, 2 * d)
            label_gap.append(rms(good, chunks(model, obs, 0.0, 2 * d)))
            spread.append(rms(good, chunks(model, obs, 1.0, 2 * d + 1)))
    label_gap, spread = np.concatenate(label_gap), np.concatenate(spread)
    return {"median_label_gap": float(np.median(label_gap)), "median_sampling_spread": float(np.median(spread)),
            "ratio": float(np.median(label_gap) / max(np.median(spread), 1e-12)),
            "observations": int(len(label_gap) // draws), "draws": draws}  # fmt: skip


def observation_batches(policy, dataset: LeRobotDataset, frames: int, batch_size: int = 64):
    """The policy's preprocessed observations of `frames` frames spread evenly over the dataset."""
    preprocessor, _ = make_pre_post_processors(policy.config, pretrained_path=policy.config.pretrained_path)
    rows = np.linspace(0, len(dataset) - 1, min(frames, len(dataset))).astype(int)
    for start in range(0, len(rows), batch_size):
        items = [dataset[int(i)] for i in rows[start : start + batch_size]]
        batch = {k: torch.stack([it[k] for it in items]) for k in items[0] if k.startswith("observation.")}
        yield preprocessor(batch)


def measure(policy_path: Path, repo_id: str, root: Path, frames: int, draws: int) -> dict:
    """The sensitivity of the checkpoint at `policy_path` on `frames` observations of the dataset at `root`."""
    policy = ContrastiveConsistencyPolicy.from_pretrained(policy_path).eval()
    policy.config.pretrained_path = policy_path
    fps = LeRobotDatasetMetadata(repo_id, root=root).fps
    deltas = {k: [i / fps for i in policy.config.observation_delta_indices] for k in policy.config.input_features}
    dataset = LeRobotDataset(repo_id, root=root, delta_timestamps=deltas)
    batches = list(tqdm(observation_batches(policy, dataset, frames), desc="observations"))
    result = {"policy": str(policy_path), "stage": policy.config.stage, **sensitivity(policy, batches, draws)}
    print(f"{policy_path}: label gap {result['median_label_gap']:.4f} vs sampling spread "
          f"{result['median_sampling_spread']:.4f}: ratio {result['ratio']:.2f}", flush=True)  # fmt: skip
    return result


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy_path", type=Path, nargs="+", required=True)
    parser.add_argument("--dataset_root", type=Path, required=True)
    parser.add_argument("--dataset_repo_id", required=True)
    parser.add_argument("--frames", type=int, default=256)
    parser.add_argument("--draws", type=int, default=4)
    parser.add_argument("--name", help="write every row into benchmarks/results/<name>.{json,md}")
    args = parser.parse_args(argv)
    rows = [measure(p, args.dataset_repo_id, args.dataset_root, args.frames, args.draws) for p in args.policy_path]
    if args.name is None:
        for row in rows:
            out = Path(row["policy"]) / "label_sensitivity.json"
            out.write_text(json.dumps({**machine_info(), **row}, indent=2) + "\n")
        return rows
    table = markdown_table(["checkpoint", "stage", "label gap", "sampling spread", "ratio"],
                           [[r["policy"], r["stage"], f"{r['median_label_gap']:.3f}",
                             f"{r['median_sampling_spread']:.3f}", f"{r['ratio']:.2f}"] for r in rows])  # fmt: skip
    write_results(REPO / "benchmarks" / "results", args.name,
                  {"dataset_root": str(args.dataset_root), "frames": args.frames, "draws": args.draws, "rows": rows},
                  "Good- against bad-conditioned chunks from the same noise (median RMS, normalised actions)",
                  table)  # fmt: skip
    return rows


if __name__ == "__main__":
    main()
