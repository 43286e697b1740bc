"""Does contrastive decoding do what it says? The plausibility filter's rates and the generator score's noise.

1. Filter: N synthetic candidate chunks (16 x 2, normalised units) drawn around a common chunk with a per-dimension
   spread; in half of the trials one of them is an injected outlier shifted by +1.0 per dimension. Reported per N
   and spread, for the filter of `policy/decoding.py` (bandwidth from the other candidates) and the former rule
   (bandwidth = median of all pairwise distances, the candidate's own included): how often the outlier is removed
   and how often a normal candidate is kept (alpha 0.1, the default).
2. Score: the generator's implicit reward of N = 4 candidates of one observation averaged over K noise draws
   (`decoding.score_draws`), on a policy (a checkpoint with --checkpoint and the observations of 32 evenly spaced
   frames of --dataset_root through its preprocessor; else random weights at the cpu U-Net size and random
   observations): the std over repeated scorings relative to the std over the candidates, and how often the picked
   candidate is the one a 64-draw score picks.
3. The batch-1 latency of `generate_chunk` (N = 4) per K, on a random-weight one-step student at the cpu U-Net size
   (latency does not depend on the weights).

Run: ``.venv/bin/python benchmarks/decoding_filter.py [--checkpoint <pretrained_model> --dataset_root <dataset>]``
(writes
``benchmarks/results/decoding_filter.{json,md}``). Seeded; 1 thread.
"""

import argparse
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from lerobot.configs import PreTrainedConfig  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata  # noqa: E402
from lerobot.processor import PolicyProcessorPipeline  # noqa: E402

from lerobot_contrastive_harness.benchmarking.policies import contrastive_policy, dummy_batch  # noqa: E402
from lerobot_contrastive_harness.benchmarking.results import markdown_table, write_results  # noqa: E402
from lerobot_contrastive_harness.benchmarking.timing import interleaved_seconds, quantiles  # noqa: E402
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConfig  # noqa: E402
from lerobot_contrastive.policy.decoding import plausible_mask  # noqa: E402
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy  # noqa: E402

OUT = REPO / "benchmarks" / "results"
ALPHA = 0.1
SHIFT = 1.0


def former_mask(candidates: torch.Tensor, alpha: float) -> torch.Tensor:
    """The former filter: bandwidth = the median of all pairwise distances, the candidate's own included."""
    flat = candidates.flatten(2)
    b, n = flat.shape[:2]
    others = ~torch.eye(n, dtype=torch.bool)
    dist = torch.cdist(flat, flat)[:, others].reshape(b, n, n - 1)
    bandwidth = dist.flatten(1).median(dim=1).values.clamp_min(1e-6).reshape(-1, 1, 1)
    density = torch.exp(-0.5 * (dist / bandwidth) ** 2).mean(dim=2)
    return density >= alpha * density.max(dim=1, keepdim=True).values


def filter_rates(n: int, spread: float, trials: int) -> dict:
    """Outlier-removal and normal-keep rates of both filters on `trials` draws with an outlier and as many without."""
    g = torch.Generator().manual_seed(n * 1000 + int(spread * 100))
    centre = torch.rand(trials, 1, 16, 2, generator=g) * 2 - 1
    clean = centre + spread * torch.randn(trials, n, 16, 2, generator=g)
    outlier = clean.clone()
    outlier[:, -1] += SHIFT
    row = {"N": n, "spread": spread, "trials": trials}
    for name, mask_of in (
        ("current", lambda c: plausible_mask(c, ALPHA)[0]),
        ("former", lambda c: former_mask(c, ALPHA)),
    ):
        with_outlier, without = mask_of(outlier), mask_of(clean)
        row[f"{name}_outlier_removed"] = (~with_outlier[:, -1]).float().mean().item()
        row[f"{name}_normal_kept_with_outlier"] = with_outlier[:, :-1].float().mean().item()
        row[f"{name}_normal_kept"] = without.float().mean().item()
    return row


def real_batch(checkpoint: Path, root: Path, observations: int) -> dict[str, torch.Tensor]:
    """The observations of `observations` evenly spaced frames of the dataset at `root`, preprocessed as in training."""
    policy_config = PreTrainedConfig.from_pretrained(checkpoint)
    keys = [k for k in policy_config.input_features if k.startswith("observation.")]
    fps = LeRobotDatasetMetadata("local/decoding_filter", root=root).fps
    deltas = [i / fps for i in policy_config.observation_delta_indices]
    dataset = LeRobotDataset("local/decoding_filter", root=root, delta_timestamps=dict.fromkeys(keys, deltas))
    frames = [dataset[i] for i in torch.linspace(0, len(dataset) - 1, observations).long().tolist()]
    batch = {k: torch.stack([f[k] for f in frames]) for k in keys}
    preprocessor = PolicyProcessorPipeline.from_pretrained(checkpoint, "policy_preprocessor.json")
    return preprocessor(batch)


def score_noise(policy: ContrastiveConsistencyPolicy, batch: dict, draws: list[int], repeats: int) -> list[dict]:
    """Per K: the scores' std over repeated scorings / std over the N candidates (median over observations), and
    the fraction of scorings that pick the candidate a 64-draw score picks."""
    policy.eval()
    n = policy.config.decoding.num_candidates
    with torch.no_grad():
        obs = policy.model.observation(batch, inference=True)
        torch.manual_seed(0)
        candidates = policy.model.sample_chunks(obs, n).clamp(-1, 1)
        policy.config.decoding.score_draws = 64
        best = policy.model.contrast_scores(obs, candidates).argmax(dim=1)
        rows = []
        for k in draws:
            policy.config.decoding.score_draws = k
            scores = torch.stack([policy.model.contrast_scores(obs, candidates) for _ in range(repeats)])  # (R, B, N)
            ratio = (scores.std(dim=0).mean(dim=1) / scores.mean(dim=0).std(dim=1).clamp_min(1e-9)).median()
            agree = (scores.argmax(dim=2) == best).float().mean()
            rows.append({"K": k, "noise_to_spread": ratio.item(), "pick_agreement_with_64": agree.item()})
    return rows


def latency(policy: ContrastiveConsistencyPolicy, draws: list[int]) -> dict:
    """Batch-1 seconds of `generate_chunk` (N candidates, filter, score) per K, interleaved; quantiles."""
    policy.eval()
    batch = dummy_batch(1)

    def chunk(k: int):
        def run():
            policy.config.decoding.score_draws = k
            with torch.no_grad():
                policy.model.generate_chunk(batch)

        return run

    times = interleaved_seconds({str(k): chunk(k) for k in draws}, rounds=20, block=5, warmup=3)
    return {k: quantiles(v) for k, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=None)
    parser.add_argument("--dataset_root", type=Path, default=None)
    parser.add_argument("--note", default="", help="how the checkpoint was made (recorded in the results)")
    parser.add_argument("--trials", type=int, default=2000)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rates = [filter_rates(n, s, args.trials) for n in (2, 3, 4, 8, 16) for s in (0.05, 0.2, 0.3, 0.5)]
    student = contrastive_policy("cpu", stage="distill", contrastive=ContrastiveConfig(mode="binary"))
    if args.checkpoint is None:
        policy, batch = student, dummy_batch(32)
        source = "random weights, cpu U-Net size, binary distill stage (the teacher scores), random observations"
    else:
        policy, batch = ContrastiveConsistencyPolicy.from_pretrained(args.checkpoint), real_batch(
            args.checkpoint, args.dataset_root, 32)  # fmt: skip
        source = f"{policy.config.stage} checkpoint {args.checkpoint}, observations of {args.dataset_root}"
    policy.config.decoding.num_candidates = student.config.decoding.num_candidates = 4
    draws = [1, 2, 4, 8, 16]
    noise = score_noise(policy, batch, draws, repeats=16)
    timing = latency(student, [1, 2, 4, 8])

    rate_rows = [[r["N"], r["spread"], *(f"{r[f'{m}_{k}']:.3f}" for m in ("current", "former")
                  for k in ("outlier_removed", "normal_kept_with_outlier", "normal_kept"))] for r in rates]  # fmt: skip
    body = (
        f"## Plausibility filter (alpha {ALPHA}, outlier +{SHIFT} per dimension, {args.trials} trials per cell)\n\n"
        + markdown_table(["N", "spread", "outlier removed", "normal kept (outlier present)", "normal kept (none)",
                          "former: outlier removed", "former: normal kept (outlier present)",
                          "former: normal kept (none)"], rate_rows)  # fmt: skip
        + f"\n## Generator score vs noise draws K ({source}; N = 4, 32 observations, 16 scorings each)\n\n"
        + markdown_table(["K", "score noise / candidate spread (median)", "pick agrees with K = 64"],
                         [[r["K"], f"{r['noise_to_spread']:.3f}", f"{r['pick_agreement_with_64']:.3f}"] for r in noise])
        + "\n## Batch-1 latency of generate_chunk (N = 4; random-weight one-step student, cpu U-Net size), ms\n\n"
        + markdown_table(["K", "median", "p10", "p90"],
                         [[k, *(f"{1000 * q[x]:.1f}" for x in ("median", "p10", "p90"))] for k, q in timing.items()])
    )  # fmt: skip
    write_results(args.out, "decoding_filter", {"filter": rates, "score_draws": noise, "latency_s": timing,
                                                "score_source": source},
                  "Contrastive decoding: filter rates and the score's noise vs draws", body, args.note)  # fmt: skip
    print(body)


if __name__ == "__main__":
    main()
