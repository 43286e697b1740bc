"""Which reference keeps the generator's contrast bounded: DSM loss after pushing bad chunks away.

A tiny policy (the tests' U-Net [16, 32]) is trained with Adam for `--steps` steps on one batch of 8 chunks that are
all labelled bad, with the DSM loss alone and with DSM + the generator's binary contrast (its push), for each
reference (`amateur` with label conditioning; `ema` and `initial` without) and for the bounded (tanh, bound 2) and
an effectively unbounded (bound 1e4) reward. Reported: the DSM loss and the own-chunk reward f at the end (mean of 4
evaluations), so a reader sees whether pushing bad chunks away wrecks denoising. Seeded; CPU, seconds per run.

Run: ``.venv/bin/python benchmarks/contrast_reference.py`` (writes ``benchmarks/results/contrast_reference.{json,md}``).
"""

import argparse
import json
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from tests.policy_helpers import train_on_bad_chunks  # noqa: E402  (the tests' tiny policy and its training)

OUT = REPO / "benchmarks" / "results"
CASES = (  # (reference, label conditioning)
    ("amateur", True),
    ("ema", False),
    ("initial", False),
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
                           "generator_weight": 1.0 if push else 0.0}  # fmt: skip
            rows.append({"reference": reference, "label_conditioning": conditioned, "push": push, "bound": bound,
                         **train_on_bad_chunks(contrastive, args.steps)})  # fmt: skip
            print(rows[-1], flush=True)
    lines = [
        "# Generator contrast: reference and bound vs the DSM loss on pushed-away bad chunks", "",
        f"Command: `.venv/bin/python benchmarks/contrast_reference.py --steps {args.steps}` (1 thread; tiny U-Net; "
        "one batch of 8 chunks, all labelled bad; DSM loss and own-chunk reward f after training).", "",
        "| reference | label conditioning | loss | reward bound | DSM loss | f of the own (bad) chunk |",
        "|---|---|---|---|---|---|",
    ]  # fmt: skip
    for r in rows:
        loss = "DSM + push" if r["push"] else "DSM only"
        bound = ("unbounded (1e4)" if r["bound"] > 100 else f"{r['bound']:g}") if r["push"] else "-"
        lines.append(f"| {r['reference']} | {r['label_conditioning']} | {loss} | {bound} | {r['dsm_loss']:.3f} | "
                     f"{r['reward_own']:+.3f} |")  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "contrast_reference.json").write_text(json.dumps({"steps": args.steps, "rows": rows}, indent=1))
    (args.out / "contrast_reference.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
