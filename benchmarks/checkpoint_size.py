"""Size of a saved model at the `gpu` profile's network size: local checkpoint vs pushed inference export.

Builds a teacher-stage and a distill-stage policy (binary contrastive mode: the student keeps its teacher for decoding) with the `gpu`
profile's U-Net (down_dims [256,512,1024], diffusion_step_embed_dim 128), saves each with `save_pretrained`
(what lerobot-train writes to checkpoints/<step>/pretrained_model) and within `inference_export()` (what
`push_model_to_hub` uploads), and reports the bytes of model.safetensors. AdamW's state in training_state/
(two tensors per trainable parameter) is computed from the parameter count.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/checkpoint_size.py
"""

import json
import tempfile
from pathlib import Path

from lerobot_contrastive_harness.experiments.variants import PROFILES
from lerobot_contrastive.policy.checkpointing import inference_export
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy
from tests.policy_helpers import make_config

RESULTS = Path(__file__).parent / "results"
MB = 1e6


def sizes() -> dict[str, dict[str, float]]:
    gpu = PROFILES["gpu"].policy
    arch = {"down_dims": tuple(json.loads(gpu["down_dims"])),
            "diffusion_step_embed_dim": int(gpu["diffusion_step_embed_dim"]), "n_groups": 8}  # fmt: skip
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        teacher = ContrastiveConsistencyPolicy(make_config(stage="teacher", mode="binary", **arch))
        for stage in ("teacher", "distill"):
            if stage == "teacher":
                policy = teacher
            else:  # a real distill build: teacher read from the teacher's saved checkpoint
                policy = ContrastiveConsistencyPolicy(
                    make_config(stage="distill", mode="binary", teacher_path=str(tmp / "teacher_full"), **arch)
                )
            policy.save_pretrained(tmp / f"{stage}_full")
            with inference_export():
                policy.save_pretrained(tmp / f"{stage}_export")
            trainable = sum(p.numel() for p in policy.get_optim_params())
            out[stage] = {
                "checkpoint_model_MB": (tmp / f"{stage}_full/model.safetensors").stat().st_size / MB,
                "pushed_model_MB": (tmp / f"{stage}_export/model.safetensors").stat().st_size / MB,
                "optimizer_state_MB": 2 * 4 * trainable / MB,
                "unet_params_M": sum(p.numel() for p in policy.model.ema.parameters()) / 1e6,
            }
    return out


def main() -> None:
    result = sizes()
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "checkpoint_size.json").write_text(json.dumps(result, indent=2))
    lines = ["| stage | U-Net params (M) | checkpoint model.safetensors (MB) | pushed model.safetensors (MB) | "
             "checkpoint optimizer state (MB) |", "|---|---|---|---|---|"]  # fmt: skip
    for stage, r in result.items():
        lines.append(f"| {stage} | {r['unet_params_M']:.1f} | {r['checkpoint_model_MB']:.0f} | "
                     f"{r['pushed_model_MB']:.0f} | {r['optimizer_state_MB']:.0f} |")  # fmt: skip
    text = "\n".join(lines)
    (RESULTS / "checkpoint_size.md").write_text(
        "# Model size at the gpu profile's U-Net\n\n`PYTHONPATH=$PWD .venv/bin/python benchmarks/checkpoint_size.py`"
        "\n\n" + text + "\n"
    )
    print(text)


if __name__ == "__main__":
    main()
