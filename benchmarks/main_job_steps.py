"""What a training step of each main-job recipe costs on CPU, side by side: the teacher at 4, 2 and 1 noise levels per
loaded sample (`noise_samples_per_item`) and the distillation at 2 and 1 Heun steps of its CTM target
(`ctm_teacher_steps`), at the main job's U-Net ([32, 64, 128]) and batch 64 with its binary contrast.

Each step is lerobot-train's own `update_policy` on one fixed normalised batch (data loading excluded: it costs
every recipe of a stage the same, ~0.04 s per step at the main job's batch, `loader_cpu.md`), the recipes
interleaved round-robin so that background load hits them alike. `steps at equal wall time` is how many steps of a
recipe take the time of 1000 steps of its stage's main-job recipe, `--data_s` per step included. Weights are random.

    .venv/bin/python benchmarks/main_job_steps.py
"""

import argparse
from pathlib import Path

import torch
from accelerate import Accelerator

from lerobot_contrastive_harness.benchmarking.policies import contrastive_policy, dummy_batch, training_step
from lerobot_contrastive_harness.benchmarking.render import main_job_steps
from lerobot_contrastive_harness.benchmarking.results import write_results
from lerobot_contrastive_harness.benchmarking.timing import interleaved_seconds, quantiles
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConfig

OUT = Path(__file__).resolve().parent / "results"
MAIN_JOB_UNET = {"down_dims": (32, 64, 128)}
# (stage, flag, value); the first of a stage is the main job's recipe before the choice on dev seeds.
RECIPES = [("teacher", "noise_samples_per_item", 4), ("teacher", "noise_samples_per_item", 2),
           ("teacher", "noise_samples_per_item", 1), ("distill", "ctm_teacher_steps", 2),
           ("distill", "ctm_teacher_steps", 1)]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--block", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (the main job's default: 2)")
    parser.add_argument("--data_s", type=float, default=0.04, help="data loading per step, s (loader_cpu.md)")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--note", default="")
    parser.add_argument("--quick", action="store_true", help="smoke run: batch 8, one step of each")
    args = parser.parse_args()
    if args.quick:
        args.rounds, args.block = 1, 1
    torch.set_num_threads(args.threads)
    accelerator, batch = Accelerator(cpu=True), dummy_batch(8 if args.quick else 64, with_action=True)
    steps = {}
    for stage, flag, value in RECIPES:
        distill = {"noise_samples_per_item": 1} if stage == "distill" else {}
        policy = contrastive_policy("cpu", stage=stage, contrastive=ContrastiveConfig(mode="binary"),
                                    **MAIN_JOB_UNET, **distill, **{flag: value})  # fmt: skip
        steps[f"{stage}, {flag}={value}"] = training_step(policy, batch, accelerator)
    seconds = interleaved_seconds(steps, args.rounds, args.block, warmup=1)
    rows, reference = {}, {}
    for (stage, _, _), name in zip(RECIPES, steps, strict=True):
        q = quantiles(seconds[name])
        reference.setdefault(stage, q["median"])
        rows[name] = {"stage": stage, "step_s": q, "steps_at_equal_wall_time": round(
            1000 * (reference[stage] + args.data_s) / (q["median"] + args.data_s))}  # fmt: skip
    payload = {"threads": args.threads, "rounds": args.rounds, "block": args.block, "data_s": args.data_s,
               "rows": rows}  # fmt: skip
    table = main_job_steps(payload)
    write_results(args.out, "main_job_steps", payload, "Training step cost of the main job's recipes (CPU)", table,
                  args.note)  # fmt: skip
    print(table)


if __name__ == "__main__":
    main()
