"""Training throughput on CPU: this policy's teacher and distill stages vs LeRobot's Diffusion Policy, same U-Net.

Each step is lerobot-train's own `update_policy` (forward, backward, gradient clipping, optimizer step, EMA
`update`) on one fixed normalised batch of 64, so data loading is excluded. The variants run in one process,
interleaved round-robin in blocks, so background load hits them alike. Weights are random.

Run: ``.venv/bin/python benchmarks/train_throughput.py`` (``--quick`` for a smoke run). Writes
``train_throughput.json`` and ``train_throughput.md`` in ``--out``.
"""

import argparse
from pathlib import Path

import torch
from accelerate import Accelerator

from lerobot_contrastive_harness.benchmarking.policies import (
    UNET_SIZES,
    contrastive_policy,
    diffusion_policy,
    dummy_batch,
    training_step,
)
from lerobot_contrastive_harness.benchmarking.results import markdown_table, write_results
from lerobot_contrastive_harness.benchmarking.timing import interleaved_seconds, quantiles
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConfig

OUT = Path(__file__).resolve().parent / "results"
BATCH_SIZE, QUICK_BATCH_SIZE = 64, 8
DIFFUSION = "diffusion (DDPM)"


def unet_passes(policy) -> str:
    """U-Net forward passes per noise level: teacher DSM 1 (with grad); distill DSM + CTM student jump in 1 pass of
    twice the batch and the EMA map of the student's jump 1 (with grad) + teacher Heun 2 per `ctm_teacher_steps`
    + EMA target 2 (no grad)."""
    if policy.config.stage == "teacher":
        return "1 (1 with grad)"
    return f"{4 + 2 * policy.config.ctm_teacher_steps} (2 with grad, one at 2x batch)"


class SeparatePasses(torch.nn.Module):
    """The generator called once per half of its batch: the distillation step as it ran before its DSM pass and
    CTM jump were batched (the same computation at two passes' cost), the "before" row of the table."""

    def __init__(self, generator: torch.nn.Module):
        super().__init__()
        self.generator = generator

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        halves = zip(*(x.chunk(2) for x in inputs), strict=True)
        return torch.cat([self.generator(*half) for half in halves])


def variants(size: str) -> dict:
    """Name -> (policy, noise levels per sample, U-Net passes per noise level, bf16 autocast)."""
    table = {}
    for stage, k in (("teacher", 4), ("teacher", 1), ("distill", 4), ("distill", 1)):
        policy = contrastive_policy(size, stage=stage, noise_samples_per_item=k)
        table[f"cc {stage}, k={k}"] = (policy, k, unet_passes(policy), False)
    critic = contrastive_policy(size, stage="teacher", contrastive=ContrastiveConfig(mode="binary", contrast="critic"))
    table["cc teacher, k=4, binary critic"] = (critic, 4, unet_passes(critic), False)
    # The main job's two stages with the binary generator contrast, in fp32 and under bf16 autocast
    # (`--policy.use_amp=true`; oneDNN runs bf16 convolutions on AMX where the CPU has it). In the teacher the
    # contrast adds, per loaded sample, 1 + generator_negatives passes with gradients and as many reference passes
    # (no gradients), independently of k; the student does not retrain it.
    for stage, k, name in (("teacher", 4, "cc teacher, k=4, binary generator contrast"),
                           ("distill", 1, "cc distill, k=1, binary")):  # fmt: skip
        for bf16 in (False, True):
            policy = contrastive_policy(size, stage=stage, noise_samples_per_item=k,
                                        contrastive=ContrastiveConfig(mode="binary"))  # fmt: skip
            passes = unet_passes(policy) + (" + 4 per sample (2 with grad)" if stage == "teacher" else "")
            table[f"cc {stage}, k={k}, binary, bf16 autocast" if bf16 else name] = (policy, k, passes, bf16)
    before = contrastive_policy(size, stage="distill", noise_samples_per_item=1,
                                contrastive=ContrastiveConfig(mode="binary"))  # fmt: skip
    before.model.generator = SeparatePasses(before.model.generator)
    steps = before.config.ctm_teacher_steps
    table["cc distill, k=1, binary, DSM and CTM jump as two passes (before)"] = (
        before, 1, f"{5 + 2 * steps} (3 with grad)", False)  # fmt: skip
    table[DIFFUSION] = (diffusion_policy(size), 1, "1 (1 with grad)", False)
    return table


def measure(size: str, batch_size: int, rounds: int, block: int, warmup: int) -> dict:
    accelerator = Accelerator(cpu=True)
    batch = dummy_batch(batch_size, with_action=True)
    policies = variants(size)
    steps = {name: training_step(policy, batch, accelerator, bf16) for name, (policy, _, _, bf16) in policies.items()}
    seconds = interleaved_seconds(steps, rounds, block, warmup)
    rows = {}
    for name, (_, k, passes, _) in policies.items():
        q = quantiles(seconds[name])
        rows[name] = {"noise_levels_per_sample": k, "unet_passes_per_noise_level": passes, "steps": len(seconds[name]),
                      "step_s": q, "samples_per_s": batch_size / q["median"],
                      "noised_samples_per_s": batch_size * k / q["median"]}  # fmt: skip
    for row in rows.values():
        row["samples_per_s_vs_diffusion"] = row["samples_per_s"] / rows[DIFFUSION]["samples_per_s"]
    return {"unet": UNET_SIZES[size], "rows": rows}


def markdown(results: dict, args) -> str:
    parts = [
        f"Fixed batch of {args.batch_size} (no data loading), one `lerobot.scripts.lerobot_train.update_policy` call per "
        f"step (forward + backward + clip + optimizer step + EMA update), {args.threads} torch threads, "
        f"{args.rounds} rounds x {args.block} steps per variant, round-robin, after {args.warmup} warm-up steps each. "
        "k = noise levels per loaded sample (`noise_samples_per_item`: the batch is repeated k times; LeRobot "
        "diffusion draws 1). samples/s counts loaded samples (what lerobot-train's `smp/s` counts); noised "
        "samples/s counts sample x noise level. `cc` = contrastive_consistency, mode=off unless noted. Where the "
        "load average above exceeds the threads, the machine was shared: absolute numbers are deflated, ratios "
        "within one table are side by side.\n"
    ]
    for size, result in results.items():
        unet = result["unet"]
        parts.append(
            f"\n## U-Net {list(unet['down_dims'])}, embed {unet['diffusion_step_embed_dim']} ({size} profile)\n\n"
        )
        parts.append(markdown_table(
            ["variant", "k", "U-Net passes per noise level", "median step s", "p10 s", "p90 s", "samples/s",
             "noised samples/s", "samples/s vs diffusion", "steps"],
            [[name, r["noise_levels_per_sample"], r["unet_passes_per_noise_level"], f"{r['step_s']['median']:.3f}",
              f"{r['step_s']['p10']:.3f}", f"{r['step_s']['p90']:.3f}", f"{r['samples_per_s']:.1f}",
              f"{r['noised_samples_per_s']:.1f}", f"{r['samples_per_s_vs_diffusion']:.2f}x", r["steps"]]
             for name, r in result["rows"].items()],
        ))  # fmt: skip
    return "".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", nargs="+", choices=sorted(UNET_SIZES), default=["cpu"])
    parser.add_argument("--batch-size", type=int, default=BATCH_SIZE)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--block", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help=f"smoke run: batch {QUICK_BATCH_SIZE}, 1 step, no warm-up")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--note", default="", help="remark on the run conditions, written into the markdown")
    args = parser.parse_args()
    if args.quick:
        args.batch_size, args.rounds, args.block, args.warmup = QUICK_BATCH_SIZE, 1, 1, 0
    torch.set_num_threads(args.threads)
    results = {size: measure(size, args.batch_size, args.rounds, args.block, args.warmup) for size in args.sizes}
    for size, result in results.items():
        print(size, {name: f"{r['samples_per_s']:.1f} smp/s" for name, r in result["rows"].items()})
    write_results(args.out, "train_throughput", {"threads": args.threads, "batch_size": args.batch_size,
                                                 "rounds": args.rounds, "block": args.block, "warmup": args.warmup,
                                                 "results": results},
                  "Training throughput, CPU", markdown(results, args), args.note)  # fmt: skip


if __name__ == "__main__":
    main()
