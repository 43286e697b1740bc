"""Which reference keeps the generator's contrast bounded: DSM loss after pushing bad chunks away.

A tiny policy (the tests' U-Net [16, 32]) is trained with Adam for `--steps` steps on one batch of 8 chunks that are
all labelled bad, with the DSM loss alone and with DSM + the generator's binary contrast (its push), for each
reference (`amateur` with label conditioning; `ema` and `frozen`, a snapshot after a third of the steps, without) and for the bounded (tanh, bound 2) and
an effectively unbounded (bound 1e4) reward. Reported: the DSM loss and the own-chunk reward f at the end (mean of 4
evaluations), so a reader sees whether pushing bad chunks away wrecks denoising. Seeded; CPU, seconds per run.

Run: ``.venv/bin/python benchmarks/contrast_reference.py`` (writes ``benchmarks/results/contrast_reference.{json,md}``).
"""

import argparse
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from lerobot_contrastive_harness.benchmarking import render  # noqa: E402
from lerobot_contrastive_harness.benchmarking.results import write_results  # noqa: E402
from tests.policy_helpers import train_on_bad_chunks  # noqa: E402  (the tests' tiny policy and its training)

OUT = REPO / "benchmarks" / "results"
CASES = (  # (reference, label conditioning)
    ("amateur", True),
    ("ema", False),
    ("frozen", False),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for reference, conditioned in CASES:
        for push, bound in ((False, 2.0), (True, 2.0), (True, 1e4)):
            contrastive = {"label_conditioning": conditioned, "reference": reference, "reward_bound": bound,
                           "generator_weight": 1.0 if push else 0.0,
                           "reference_warmup_steps": max(1, args.steps // 3)}  # fmt: skip
            rows.append({"reference": reference, "label_conditioning": conditioned, "push": push, "bound": bound,
                         **train_on_bad_chunks(contrastive, args.steps)})  # fmt: skip
            print(rows[-1], flush=True)
    payload = {"steps": args.steps, "rows": rows}
    body = render.contrast_reference(payload)
    write_results(args.out, "contrast_reference", payload,
                  "Generator contrast: reference and bound vs the DSM loss on pushed-away bad chunks",
                  body, "1 thread; tiny U-Net; one batch of 8 chunks, all labelled bad; DSM loss and own-chunk reward f "
                  "after training; the frozen reference is snapshot after a third of the steps.")  # fmt: skip
    print(body)


if __name__ == "__main__":
    main()
