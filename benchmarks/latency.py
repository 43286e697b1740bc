"""Per-chunk inference latency at batch 1 on CPU: this policy vs LeRobot's Diffusion Policy, same U-Net.

Times `predict_action_chunk` on one normalised observation (pre/post-processors excluded for every policy)
for: the contrastive_consistency student (binary mode, the policy's defaults) at 1 and 3 steps, its EDM teacher
(Heun), contrastive decoding with N = 2, 4 (the default N), 8 and 16 candidates scored as by default (`generator`:
the frozen teacher's implicit reward f, one extra batched pass of expert + amateur over `decoding.score_draws`
noise draws), N = 4 and 16 scored by the
separate MLP critic (`contrast=critic`), and `lerobot.policies.diffusion` with 100 DDPM and 10 DDIM steps. All
variants run in one process, interleaved round-robin in blocks, so background load hits them alike. Weights are
random (latency does not depend on them). The load average at the start and the end is recorded.

It also writes a roofline for decoding: the FLOPs of N = 1 and of N = 16 (torch's FlopCounterMode) and this
machine's measured fp32 GEMM rate give the least time the extra FLOPs can add to the N = 1 latency, hence the
lowest N = 16 / N = 1 ratio any implementation of that decoding could reach here.

Run: ``OMP_NUM_THREADS=2 .venv/bin/python benchmarks/latency.py --threads 2`` and
``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/latency.py --threads 1 --out benchmarks/results/latency_1thread``
(``--quick`` for a smoke run, ``--sizes cpu gpu`` to add the GPU-profile U-Net). Writes ``latency.json``,
``latency.md`` and ``latency.png`` in ``--out``.
"""

import argparse
import os
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from lerobot_contrastive_harness.benchmarking.policies import (  # noqa: E402
    UNET_SIZES,
    contrastive_policy,
    diffusion_policy,
    dummy_batch,
)
from lerobot_contrastive_harness.benchmarking.results import markdown_table, write_results  # noqa: E402
from lerobot_contrastive_harness.benchmarking.timing import interleaved_seconds, quantiles  # noqa: E402
from lerobot_contrastive.policy.configuration_contrastive_consistency import (  # noqa: E402
    ContrastiveConfig,
    DecodingConfig,
)

OUT = Path(__file__).resolve().parent / "results"
BINARY = ContrastiveConfig(mode="binary")  # the defaults: generator contrast, decoding scored by the teacher's f
CRITIC = ContrastiveConfig(mode="binary", contrast="critic")
ONE_STEP, DDPM, DDIM = "cc 1 step", "diffusion DDPM 100", "diffusion DDIM 10"
CANDIDATES = (2, 4, 8, 16)
CRITIC_CANDIDATES = (4, 16)
DRAWS = DecodingConfig().score_draws  # noise draws of the default score (expert + amateur per draw)


def decoded_name(n: int, score: str = "generator") -> str:
    return f"cc 1 step N={n} {score}"


N16 = decoded_name(16)


def variants(size: str) -> dict:
    """Name -> (policy, U-Net passes per chunk) for one U-Net size."""

    def policy(n: int = 1, contrastive: ContrastiveConfig = BINARY, **overrides):
        # N is always explicit: a contrastive mode's default N (4) must not leak into the N = 1 rows.
        return contrastive_policy(size, contrastive=contrastive, decoding=DecodingConfig(num_candidates=n),
                                  **{"stage": "distill", **overrides})  # fmt: skip

    return {
        ONE_STEP: (policy(), "1"),
        "cc 3 steps": (policy(inference_steps=3), "3"),
        "cc teacher Heun 10": (policy(stage="teacher"), "20"),
        **{decoded_name(n): (policy(n), f"1 (batch {n}) + teacher's f (batch {2 * n * DRAWS})") for n in CANDIDATES},
        **{decoded_name(n, "critic"): (policy(n, CRITIC), f"1 (batch {n}) + critic") for n in CRITIC_CANDIDATES},
        DDPM: (diffusion_policy(size, "DDPM", 100), "100"),
        DDIM: (diffusion_policy(size, "DDIM", 10), "10"),
    }


def gemm_gflops(size: int = 1024, calls: int = 30) -> float:
    """This machine's fp32 matrix-multiply rate (GFLOP/s) at the current torch thread count."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    for _ in range(3):
        a @ b
    start = time.perf_counter()
    for _ in range(calls):
        a @ b
    return 2 * size**3 * calls / (time.perf_counter() - start) / 1e9


def mflop(policy, batch) -> float:
    """MFLOP of one `predict_action_chunk` call (torch's FlopCounterMode)."""
    counter = FlopCounterMode(display=False)
    with counter:
        policy.predict_action_chunk(batch)
    return counter.get_total_flops() / 1e6


def roofline(policies: dict, batch, one_step_ms: float) -> dict:
    """Least N = 16 / N = 1 ratio here: N = 1 latency + N = 16's extra FLOPs at the measured GEMM rate."""
    one, sixteen = mflop(policies[ONE_STEP][0], batch), mflop(policies[N16][0], batch)
    gflops = gemm_gflops()
    extra_ms = (sixteen - one) / gflops
    return {"mflop_n1": one, "mflop_n16": sixteen, "gemm_gflops": gflops, "least_extra_ms_n16": extra_ms,
            "least_ratio_n16": (one_step_ms + extra_ms) / one_step_ms}  # fmt: skip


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
        bound = roofline(policies, batch, one_step)
    ratios = {
        "one_step_speedup_vs_ddpm100": rows[DDPM]["median"] / one_step,
        "one_step_speedup_vs_ddim10": rows[DDIM]["median"] / one_step,
        **{f"{name} / N=1": rows[name]["median"] / one_step for name in rows if " N=" in name},
    }
    targets = {
        "one step >= 50x faster than DDPM 100": ratios["one_step_speedup_vs_ddpm100"] >= 50,
        "one step >= 5x faster than DDIM 10": ratios["one_step_speedup_vs_ddim10"] >= 5,
        "N=16 (default score) <= 2x N=1": ratios[f"{N16} / N=1"] <= 2,
    }
    return {"unet": UNET_SIZES[size], "rows": rows, "ratios": ratios, "targets": targets, "roofline": bound}


def markdown(results: dict, args) -> str:
    parts = [
        f"Batch 1, `predict_action_chunk` (16-step chunk, 8 executed), random weights, {args.threads} torch threads. "
        f"{args.rounds} rounds x {args.block} calls per variant, round-robin, after {args.warmup} warm-up calls each; "
        "ms per chunk. `cc` = contrastive_consistency (distill stage unless noted, contrastive.mode=binary, "
        "default decoding score `generator`: the frozen teacher's f; `critic`: contrast=critic); "
        "diffusion = `lerobot.policies.diffusion` (state-based) at the same U-Net sizes. Ratios within one table "
        "are side by side (same process, interleaved).\n"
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
        bound = result["roofline"]
        parts.append(
            f"\nRoofline of decoding: N=1 is {bound['mflop_n1']:.1f} MFLOP and N=16 (default score) "
            f"{bound['mflop_n16']:.1f} MFLOP; this machine multiplies fp32 matrices at {bound['gemm_gflops']:.0f} "
            f"GFLOP/s with {args.threads} threads, so N=16 adds at least {bound['least_extra_ms_n16']:.1f} ms to "
            f"N=1's {result['rows'][ONE_STEP]['median']:.1f} ms: N=16 / N=1 >= {bound['least_ratio_n16']:.2f} for "
            "any implementation at full GEMM speed.\n"
        )
    return "".join(parts)


def plot(results: dict, path: Path) -> None:
    """Left: every variant (log scale). Right: ms per chunk against the number of decoding candidates."""
    fig, axes = plt.subplots(len(results), 2, figsize=(14, 4.5 * len(results)), squeeze=False)
    for (bars, curve), result in zip(axes, results.values(), strict=True):
        rows, unet = result["rows"], list(result["unet"]["down_dims"])
        names = list(rows)
        medians = [rows[n]["median"] for n in names]
        errors = [
            [rows[n]["median"] - rows[n]["p10"] for n in names],
            [rows[n]["p90"] - rows[n]["median"] for n in names],
        ]
        colors = ["tab:gray" if n.startswith("diffusion") else "tab:blue" for n in names]
        bars.barh(names, medians, xerr=errors, color=colors, capsize=3)
        bars.set_xscale("log")
        bars.invert_yaxis()
        bars.set_xlabel("ms per chunk (median, p10-p90), log scale")
        bars.set_title(f"batch 1, CPU, U-Net {unet}")

        counts = [1, *CANDIDATES]
        one = rows[ONE_STEP]["median"]
        measured = [one, *(rows[decoded_name(n)]["median"] for n in CANDIDATES)]
        per_candidate = result["roofline"]["least_extra_ms_n16"] / 15  # FLOPs grow linearly in N
        curve.plot(counts, measured, "o-", label="measured (default score: the teacher's f)")
        critic = [rows[decoded_name(n, "critic")]["median"] for n in CRITIC_CANDIDATES]
        curve.plot(CRITIC_CANDIDATES, critic, "s:", label="measured (critic score)")
        curve.plot(
            counts, [one + (n - 1) * per_candidate for n in counts], "--", label="roofline: N=1 + FLOPs at GEMM speed"
        )
        curve.axhline(2 * one, color="tab:red", linestyle=":", label="2 x N=1 (target at N=16)")
        curve.set_xscale("log", base=2)
        curve.set_xticks(counts, [str(n) for n in counts])
        curve.set_xlabel("candidates N (one batched U-Net pass)")
        curve.set_ylabel("ms per chunk (median)")
        curve.set_title(f"decoding cost against N, U-Net {unet}")
        curve.legend()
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
    load_at_start = os.getloadavg()
    results = {size: measure(size, args.rounds, args.block, args.warmup) for size in args.sizes}
    for size, result in results.items():
        print(size, {k: f"{v:.2f}" for k, v in result["ratios"].items()}, result["targets"])
    write_results(args.out, "latency", {"load_average_at_start": load_at_start, "score_draws": DRAWS, "threads": args.threads, "rounds": args.rounds, "block": args.block,
                                        "warmup": args.warmup, "results": results},
                  "Per-chunk inference latency, batch 1, CPU", markdown(results, args), args.note)  # fmt: skip
    plot(results, args.out / "latency.png")


if __name__ == "__main__":
    main()
