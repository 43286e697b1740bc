"""Does a label-conditioned policy listen to its label? Good- against bad-conditioned chunks from the same noise.

    .venv/bin/python benchmarks/label_sensitivity.py --policy_path=<run>/checkpoints/last/pretrained_model \\
        --dataset_root=<annotated dataset> --dataset_repo_id=<its id> [--frames 256] [--draws 4] [--out_dir DIR]

For `frames` observations drawn evenly from the dataset (the policy's preprocessor normalises them), each with
`draws` noise draws: the chunk decoded under the "good" condition and under the "bad" one from the SAME noise
(one-step student: its one pass; teacher: its Heun sampler, guidance included), in normalised action units.
Reports the median over observations of |good - bad| (RMS over the chunk) beside the spread of the sampler itself,
|good(noise 1) - good(noise 2)|; their ratio near 0 means the label is ignored (the conditioning carries nothing),
near or above 1 that it moves the chunk as much as the sampling noise does. Writes `label_sensitivity.json`.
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
        batch = {k: torch.stack([it[k] for it in items]) for k in items[0] if isinstance(items[0][k], torch.Tensor)}
        yield preprocessor(batch)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy_path", type=Path, required=True)
    parser.add_argument("--dataset_root", type=Path, required=True)
    parser.add_argument("--dataset_repo_id", required=True)
    parser.add_argument("--frames", type=int, default=256)
    parser.add_argument("--draws", type=int, default=4)
    parser.add_argument("--out_dir", type=Path)
    args = parser.parse_args(argv)
    policy = ContrastiveConsistencyPolicy.from_pretrained(args.policy_path).eval()
    policy.config.pretrained_path = args.policy_path
    fps = LeRobotDatasetMetadata(args.dataset_repo_id, root=args.dataset_root).fps
    deltas = {k: [i / fps for i in policy.config.observation_delta_indices] for k in policy.config.input_features}
    dataset = LeRobotDataset(args.dataset_repo_id, root=args.dataset_root, delta_timestamps=deltas)
    batches = list(tqdm(observation_batches(policy, dataset, args.frames), desc="observations"))
    result = {**machine_info(), "policy": str(args.policy_path), "stage": policy.config.stage,
              **sensitivity(policy, batches, args.draws)}  # fmt: skip
    out = args.out_dir or args.policy_path
    (out / "label_sensitivity.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"label gap {result['median_label_gap']:.4f} vs sampling spread {result['median_sampling_spread']:.4f}: "
          f"ratio {result['ratio']:.2f}", flush=True)  # fmt: skip
    return result


if __name__ == "__main__":
    main()
