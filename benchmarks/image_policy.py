"""Image observations on CPU: training step time and batch-1 chunk latency vs LeRobot's Diffusion Policy.

Both policies see the hub's lerobot/pusht observations (one 96x96 camera + the agent position, 2 frames) through
the same encoder, LeRobot's DiffusionRgbEncoder (ResNet18, GroupNorm, crop 84, 32 spatial-softmax keypoints,
random weights) and the same U-Net size. Training steps are lerobot-train's own `update_policy` on one fixed
normalised batch (no data loading); latency is `predict_action_chunk` on one observation. Variants run in one
process, interleaved round-robin, so background load hits them alike. Also measured: the encoder's share of
each (the vision FLOPs by torch's FlopCounterMode) and LeRobotDataset's image-sample loading rate (PNG decode
of 2 frames + a 16-action chunk per sample), the inputs of the `gpu` image profile's runtime estimate.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/image_policy.py`` (``--quick`` for a smoke run). Writes
``image_policy.json`` and ``image_policy.md`` in ``--out``.
"""

import argparse
import random
import tempfile
import time
from pathlib import Path

import torch
from accelerate import Accelerator
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from torch.utils.flop_counter import FlopCounterMode

from lerobot_contrastive_harness.benchmarking.policies import (
    UNET_SIZES,
    VISION,
    contrastive_policy,
    diffusion_policy,
    dummy_batch,
    training_step,
)
from lerobot_contrastive_harness.benchmarking.results import markdown_table, write_results
from lerobot_contrastive_harness.benchmarking.timing import interleaved_seconds, quantiles
from lerobot_contrastive.data.simulated import simulate_episodes
from lerobot_contrastive.data.zarr_import import FPS, write_pusht_dataset
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConfig, DecodingConfig

OUT = Path(__file__).resolve().parent / "results"
DIFFUSION = "diffusion (DDPM)"


def train_variants(size: str) -> dict:
    """Name -> policy (mode off unless noted: the critic adds a small MLP, the encoder dominates)."""
    return {
        "cc teacher, k=1": contrastive_policy(size, images=True, noise_samples_per_item=1),
        "cc teacher, k=4": contrastive_policy(size, images=True, noise_samples_per_item=4),
        "cc teacher, k=1, binary critic": contrastive_policy(
            size, images=True, noise_samples_per_item=1, contrastive=ContrastiveConfig(mode="binary")
        ),
        "cc distill, k=1": contrastive_policy(size, images=True, stage="distill", noise_samples_per_item=1),
        DIFFUSION: diffusion_policy(size, images=True),
    }


def latency_variants(size: str) -> dict:
    binary = ContrastiveConfig(mode="binary")
    return {
        "cc 1 step, N=1": contrastive_policy(size, images=True, stage="distill"),
        "cc 1 step, N=4": contrastive_policy(
            size, images=True, stage="distill", contrastive=binary, decoding=DecodingConfig(num_candidates=4)
        ),  # fmt: skip
        "cc teacher, Heun 10": contrastive_policy(size, images=True),
        "diffusion DDIM 10": diffusion_policy(size, "DDIM", 10, images=True),
        "diffusion DDPM 100": diffusion_policy(size, "DDPM", 100, images=True),
    }


def encoder_flops(batch_size: int) -> dict:
    """FLOPs per sample of the vision encoder (2 frames) and of a whole cc teacher k=1 training step."""
    policy = contrastive_policy("cpu", images=True, noise_samples_per_item=1)
    batch = dummy_batch(batch_size, with_action=True, images=True)
    with FlopCounterMode(display=False) as vision:
        policy.model.observation_encoder(batch).sum().backward()
    policy.zero_grad()
    out = {"vision_fwd_bwd_per_sample": vision.get_total_flops() / batch_size}
    for size in UNET_SIZES:
        policy = contrastive_policy(size, images=True, noise_samples_per_item=1)
        with FlopCounterMode(display=False) as step:
            policy.forward(batch)[0].backward()
        out[f"teacher_step_per_sample_{size}"] = step.get_total_flops() / batch_size
    return out


def loader_rate(samples: int) -> dict:
    """Samples/s of LeRobotDataset on a tiny pusht_image-schema dataset, with the policy's delta timestamps."""
    with tempfile.TemporaryDirectory() as tmp:
        write_pusht_dataset(simulate_episodes(2, 60, seed=0, images=True), "bench/img", Path(tmp) / "ds",
                            schema="image")  # fmt: skip
        deltas = {"observation.image": [-1 / FPS, 0.0], "observation.state": [-1 / FPS, 0.0],
                  "action": [i / FPS for i in range(-1, 15)]}  # fmt: skip
        ds = LeRobotDataset("bench/img", root=Path(tmp) / "ds", delta_timestamps=deltas)
        indices = [random.Random(0).randrange(len(ds)) for _ in range(samples)]
        ds[indices[0]]
        start = time.perf_counter()
        for i in indices:
            ds[i]
        seconds = time.perf_counter() - start
    return {"samples": samples, "samples_per_s": samples / seconds}


def measure(args) -> dict:
    accelerator = Accelerator(cpu=True)
    batch = dummy_batch(args.batch_size, with_action=True, images=True)
    policies = train_variants("cpu")
    steps = {name: training_step(policy, batch, accelerator) for name, policy in policies.items()}
    encoder = policies["cc teacher, k=1"].model.observation_encoder

    def encoder_step():
        encoder(batch).sum().backward()

    steps["vision encoder alone (fwd + bwd)"] = encoder_step
    train = interleaved_seconds(steps, args.rounds, 1, args.warmup)
    obs = {k: v[:1] for k, v in dummy_batch(1, images=True).items()}
    chunkers = latency_variants("cpu")
    for policy in chunkers.values():
        policy.eval()
    calls = {name: (lambda p=p: p.predict_action_chunk(dict(obs))) for name, p in chunkers.items()}
    ema_encoder = chunkers["cc teacher, Heun 10"].model.ema_observation_encoder
    calls["vision encoder alone"] = lambda: ema_encoder(obs)
    with torch.no_grad():
        latency = interleaved_seconds(calls, args.rounds, args.block, args.warmup)
    return {
        "train": {name: {**quantiles(s), "samples_per_s": args.batch_size / quantiles(s)["median"]}
                  for name, s in train.items()},
        "latency": {name: quantiles(s) for name, s in latency.items()},
        "flops": encoder_flops(2),
        "loader": loader_rate(args.loader_samples),
    }  # fmt: skip


def markdown(r: dict, args) -> str:
    diffusion = r["train"][DIFFUSION]["median"]
    train = markdown_table(
        ["variant", "median step s", "p10 s", "p90 s", "samples/s", "step time vs diffusion"],
        [[n, f"{q['median']:.3f}", f"{q['p10']:.3f}", f"{q['p90']:.3f}", f"{q['samples_per_s']:.1f}",
          f"{q['median'] / diffusion:.2f}x"] for n, q in r["train"].items()],
    )  # fmt: skip
    one = r["latency"]["cc 1 step, N=1"]["median"]
    latency = markdown_table(
        ["variant", "median ms", "p10 ms", "p90 ms", "vs cc 1 step N=1"],
        [[n, f"{1e3 * q['median']:.1f}", f"{1e3 * q['p10']:.1f}", f"{1e3 * q['p90']:.1f}", f"{q['median'] / one:.2f}x"]
         for n, q in r["latency"].items()],
    )  # fmt: skip
    f = r["flops"]
    return (
        f"Encoder: LeRobot `DiffusionRgbEncoder` {VISION}; one camera 96x96 + agent position, 2 frames; U-Net "
        f"{list(UNET_SIZES['cpu']['down_dims'])}. Training: fixed batch of {args.batch_size}, `update_policy` "
        f"(forward, backward, clip, optimizer step, EMA update), {args.rounds} rounds after {args.warmup} warm-up "
        "steps. k = noise levels per loaded sample; the observation is encoded once per step whatever k is, and "
        "in distillation once for student, EMA target and teacher (the encoder is frozen there, so its backward "
        "pass is skipped). `cc` = contrastive_consistency.\n\n## Training step\n\n" + train
        + f"\n## Chunk latency, batch 1 (`predict_action_chunk`, {args.rounds} x {args.block} calls)\n\n" + latency
        + "\n## Inputs of the GPU estimate\n\n"
        + f"- vision encoder forward + backward: {f['vision_fwd_bwd_per_sample'] / 1e9:.2f} GFLOP per sample "
        "(2 frames at 84x84)\n"
        + "".join(f"- cc teacher k=1 training step ({s} U-Net): {f[f'teacher_step_per_sample_{s}'] / 1e9:.2f} GFLOP "
                  "per sample\n" for s in UNET_SIZES)
        + f"- LeRobotDataset image samples (2 PNG frames + 16 actions each), one process: "
        f"{r['loader']['samples_per_s']:.0f} samples/s over {r['loader']['samples']} random samples\n"
    )  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--block", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--loader-samples", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the committed run: 1)")
    parser.add_argument("--quick", action="store_true", help="smoke run: batch 2, 1 round, no warm-up")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--note", default="", help="remark on the run conditions, written into the markdown")
    args = parser.parse_args()
    if args.quick:
        args.batch_size, args.rounds, args.block, args.warmup, args.loader_samples = 2, 1, 1, 0, 5
    torch.set_num_threads(args.threads)
    result = measure(args)
    for part in ("train", "latency"):
        print(part, {name: f"{q['median']:.3f} s" for name, q in result[part].items()})
    write_results(args.out, "image_policy", {"batch_size": args.batch_size, "rounds": args.rounds, **result},
                  "Image observations: training step and latency, CPU", markdown(result, args), args.note)  # fmt: skip


if __name__ == "__main__":
    main()
