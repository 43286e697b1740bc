"""Per-chunk inference latency at batch 1 on CPU: this policy vs LeRobot's Diffusion Policy, same U-Net.

Times `predict_action_chunk` on one normalised observation (pre/post-processors excluded for every policy)
for: the contrastive_consistency student at 1 and 3 steps, its EDM teacher (Heun), contrastive decoding
with N = 16 candidates (score critic / expert_amateur / both) against N = 1, and `lerobot.policies.diffusion`
with 100 DDPM and 10 DDIM steps. All variants run in one process, interleaved round-robin in blocks, so
background load hits them alike. Weights are random (latency does not depend on them).

Run: ``.venv/bin/python benchmarks/latency.py`` (``--quick`` for a smoke run, ``--sizes cpu gpu`` to add the
GPU-profile U-Net). Writes ``latency.json``, ``latency.md`` and ``latency.png`` in ``--out``.
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from lerobot_contrastive.benchmarking import (  # noqa: E402
    UNET_SIZES,
    contrastive_policy,
    diffusion_policy,
    dummy_batch,
    interleaved_seconds,
    markdown_table,
    quantiles,
    write_results,
)
from lerobot_contrastive.policy.configuration_contrastive_consistency import (  # noqa: E402
    ContrastiveConfig,
    DecodingConfig,
)

OUT = Path(__file__).resolve().parent / "results"
# Critic and quality conditioning present in every contrastive variant, so N = 1 vs N = 16 differ only by decoding.
BINARY = ContrastiveConfig(mode="binary")
ONE_STEP, N16, DDPM, DDIM = "cc 1 step", "cc 1 step N=16 critic", "diffusion DDPM 100", "diffusion DDIM 10"


def variants(size: str) -> dict:
    """Name -> (policy, U-Net passes per chunk) for one U-Net size."""

    def decoded(score: str):
        return contrastive_policy(
            size, stage="distill", contrastive=BINARY, decoding=DecodingConfig(num_candidates=16, score=score)
        )

    return {
        ONE_STEP: (contrastive_policy(size, stage="distill", contrastive=BINARY), "1"),
        "cc 3 steps": (contrastive_policy(size, stage="distill", contrastive=BINARY, inference_steps=3), "3"),
        "cc teacher Heun 10": (contrastive_policy(size, stage="teacher", contrastive=BINARY), "20"),
        N16: (decoded("critic"), "1 (batch 16) + critic"),
        "cc 1 step N=16 expert_amateur": (decoded("expert_amateur"), "1 (batch 16) + 1 (batch 32)"),
        "cc 1 step N=16 both": (decoded("both"), "1 (batch 16) + 1 (batch 32) + critic"),
        DDPM: (diffusion_policy(size, "DDPM", 100), "100"),
        DDIM: (diffusion_policy(size, "DDIM", 10), "10"),
    }


def measure(size: str, rounds: int, block: int, warmup: int) -> dict:
    batch = dummy_batch(1)
    policies = variants(size)
    calls = {}
    for name, (policy, _) in policies.items():
        policy.eval()
        calls[name] = lambda policy=policy: policy.predict_action_chunk(batch)
    with torch.inference_mode():
        seconds = interleaved_seconds(calls, rounds, block, warmup)
    rows = {
        name: {"network_passes": passes, "calls": len(seconds[name]),
               **{k: 1000 * v for k, v in quantiles(seconds[name]).items()}}
        for name, (_, passes) in policies.items()
    }  # fmt: skip
    one_step = rows[ONE_STEP]["median"]
    ratios = {
        "one_step_speedup_vs_ddpm100": rows[DDPM]["median"] / one_step,
        "one_step_speedup_vs_ddim10": rows[DDIM]["median"] / one_step,
        **{f"{name} / N=1": rows[name]["median"] / one_step for name in rows if "N=16" in name},
    }
    targets = {
        "one step >= 50x faster than DDPM 100": ratios["one_step_speedup_vs_ddpm100"] >= 50,
        "one step >= 5x faster than DDIM 10": ratios["one_step_speedup_vs_ddim10"] >= 5,
        "N=16 (critic) <= 2x N=1": ratios[f"{N16} / N=1"] <= 2,
    }
    return {"unet": UNET_SIZES[size], "rows": rows, "ratios": ratios, "targets": targets}


def markdown(results: dict, args) -> str:
    parts = [
        f"Batch 1, `predict_action_chunk` (16-step chunk, 8 executed), random weights, {args.threads} torch threads. "
        f"{args.rounds} rounds x {args.block} calls per variant, round-robin, after {args.warmup} warm-up calls each; "
        "ms per chunk. `cc` = contrastive_consistency (distill stage unless noted, contrastive.mode=binary); "
        "diffusion = `lerobot.policies.diffusion` (state-based) at the same U-Net sizes. The machine was shared with "
        "another engineer's training runs (see the load average above): absolute numbers are inflated and noisy, "
        "ratios within one table are side by side.\n"
    ]
    for size, result in results.items():
        unet = result["unet"]
        parts.append(
            f"\n## U-Net {list(unet['down_dims'])}, embed {unet['diffusion_step_embed_dim']}, kernel "
            f"{unet['kernel_size']}, groups {unet['n_groups']} ({size} profile)\n\n"
        )
        parts.append(markdown_table(
            ["variant", "U-Net passes", "median ms", "p10 ms", "p90 ms", "calls"],
            [[name, r["network_passes"], f"{r['median']:.2f}", f"{r['p10']:.2f}", f"{r['p90']:.2f}", r["calls"]]
             for name, r in result["rows"].items()],
        ))  # fmt: skip
        parts.append("\n" + markdown_table(["ratio of medians", "value"],
                                           [[k, f"{v:.2f}"] for k, v in result["ratios"].items()]))  # fmt: skip
        parts.append("\n" + markdown_table(["target", "pass"],
                                           [[k, "PASS" if v else "FAIL"] for k, v in result["targets"].items()]))  # fmt: skip
    return "".join(parts)


def plot(results: dict, path: Path) -> None:
    fig, axes = plt.subplots(1, len(results), figsize=(7 * len(results), 4.5), squeeze=False)
    for ax, (size, result) in zip(axes[0], results.items(), strict=True):
        names = list(result["rows"])
        rows = [result["rows"][n] for n in names]
        medians = [r["median"] for r in rows]
        errors = [[r["median"] - r["p10"] for r in rows], [r["p90"] - r["median"] for r in rows]]
        colors = ["tab:gray" if n.startswith("diffusion") else "tab:blue" for n in names]
        ax.barh(names, medians, xerr=errors, color=colors, capsize=3)
        ax.set_xscale("log")
        ax.invert_yaxis()
        ax.set_xlabel("ms per chunk (median, p10-p90), log scale")
        ax.set_title(f"batch 1, CPU, U-Net {list(result['unet']['down_dims'])}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", nargs="+", choices=sorted(UNET_SIZES), default=["cpu"])
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--block", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="smoke run: 2 calls per variant, no warm-up")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--note", default="", help="remark on the run conditions, written into the markdown")
    args = parser.parse_args()
    if args.quick:
        args.rounds, args.block, args.warmup = 1, 2, 0
    torch.set_num_threads(args.threads)
    results = {size: measure(size, args.rounds, args.block, args.warmup) for size in args.sizes}
    for size, result in results.items():
        print(size, {k: f"{v:.2f}" for k, v in result["ratios"].items()}, result["targets"])
    write_results(args.out, "latency", {"threads": args.threads, "rounds": args.rounds, "block": args.block,
                                        "warmup": args.warmup, "results": results},
                  "Per-chunk inference latency, batch 1, CPU", markdown(results, args), args.note)  # fmt: skip
    plot(results, args.out / "latency.png")


if __name__ == "__main__":
    main()
