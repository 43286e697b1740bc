"""Benchmark helpers: random-weight policies on dummy Push-T batches, interleaved timing, result files.

Observations are state + keypoints (`images=False`) or, as the hub's lerobot/pusht, a 96x96 camera + state
(`images=True`) through the same LeRobot vision encoder in both policies (`VISION`).
Used by `benchmarks/latency.py`, `benchmarks/train_throughput.py` and `benchmarks/image_policy.py`. Weights are random (timing does
not depend on them); the distill stage is built as if loaded from a checkpoint, so it needs no teacher.
"""

import json
import os
import platform
import shlex
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from accelerate import Accelerator
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
from lerobot.scripts.lerobot_train import update_policy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGE, OBS_STATE
from lerobot.utils.logging_utils import AverageMeter, MetricsTracker

from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.modeling_contrastive_consistency import (
    _LOADING_CHECKPOINT,
    ContrastiveConsistencyPolicy,
)

# U-Net sizes shared by both policies: the plugin's CPU default and its GPU profile.
UNET_SIZES = {
    "cpu": {"down_dims": (64, 128, 256), "diffusion_step_embed_dim": 64, "kernel_size": 5, "n_groups": 8},
    "gpu": {"down_dims": (256, 512, 1024), "diffusion_step_embed_dim": 128, "kernel_size": 5, "n_groups": 8},
}
# Chunk structure shared by both policies (the plugin's defaults).
CHUNK = {"n_obs_steps": 2, "horizon": 16, "n_action_steps": 8}
STATE_DIM, ENV_DIM, ACTION_DIM = 2, 16, 2
IMAGE_SHAPE = (3, 96, 96)
# Vision settings shared by both policies (same field names in both configs): LeRobot diffusion's Push-T
# defaults except pretrained weights (off: torchvision downloads them).
VISION = {"vision_backbone": "resnet18", "crop_shape": (84, 84), "crop_is_random": True,
          "pretrained_backbone_weights": None, "use_group_norm": True, "spatial_softmax_num_keypoints": 32}  # fmt: skip


def _features(images: bool = False) -> dict:
    second = (OBS_IMAGE, PolicyFeature(FeatureType.VISUAL, IMAGE_SHAPE)) if images else (
        OBS_ENV_STATE, PolicyFeature(FeatureType.ENV, (ENV_DIM,)))  # fmt: skip
    return {
        "input_features": {OBS_STATE: PolicyFeature(FeatureType.STATE, (STATE_DIM,)), second[0]: second[1]},
        "output_features": {ACTION: PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
    }


def contrastive_policy(size: str, images: bool = False, **overrides) -> ContrastiveConsistencyPolicy:
    """The plugin's policy at U-Net `size` ("cpu"|"gpu") with config `overrides` (e.g. stage, decoding)."""
    torch.manual_seed(0)
    vision = VISION if images else {}
    config = ContrastiveConsistencyConfig(
        device="cpu", **UNET_SIZES[size], **CHUNK, **_features(images), **vision, **overrides
    )
    token = _LOADING_CHECKPOINT.set(True)
    try:
        return ContrastiveConsistencyPolicy(config)
    finally:
        _LOADING_CHECKPOINT.reset(token)


def diffusion_policy(size: str, scheduler: str = "DDPM", steps: int = 100, images: bool = False) -> DiffusionPolicy:
    """LeRobot's Diffusion Policy at the same U-Net `size` (and vision encoder), sampling with `steps` of `scheduler`."""
    torch.manual_seed(0)
    vision = VISION if images else {}
    config = DiffusionConfig(
        device="cpu", **UNET_SIZES[size], **CHUNK, **_features(images), **vision, noise_scheduler_type=scheduler,
        num_inference_steps=steps,
    )  # fmt: skip
    return DiffusionPolicy(config)


def dummy_batch(batch_size: int, with_action: bool = False, images: bool = False) -> dict[str, torch.Tensor]:
    """A normalised batch with the shapes lerobot-train / the env feed the policies."""
    g = torch.Generator().manual_seed(0)
    n_obs, horizon = CHUNK["n_obs_steps"], CHUNK["horizon"]
    batch = {OBS_STATE: torch.rand(batch_size, n_obs, STATE_DIM, generator=g) * 2 - 1}
    if images:
        batch[OBS_IMAGE] = torch.randn(batch_size, n_obs, *IMAGE_SHAPE, generator=g)
    else:
        batch[OBS_ENV_STATE] = torch.rand(batch_size, n_obs, ENV_DIM, generator=g) * 2 - 1
    if with_action:
        batch[ACTION] = torch.rand(batch_size, horizon, ACTION_DIM, generator=g) * 2 - 1
        batch["action_is_pad"] = torch.zeros(batch_size, horizon, dtype=torch.bool)
        batch["quality.label"] = (torch.arange(batch_size) % 2).float()
        batch["quality.score"] = torch.rand(batch_size, generator=g)
    return batch


def training_step(policy, batch: dict, accelerator: Accelerator):
    """One lerobot-train `update_policy` call on `batch` with the policy's own optimizer preset."""
    preset = policy.config.get_optimizer_preset()
    optimizer = preset.build(policy.get_optim_params())
    meters = {name: AverageMeter(name) for name in ("loss", "grad_norm", "lr", "update_s")}
    tracker = MetricsTracker(len(batch["action"]), 1, 1, meters, accelerator=accelerator)
    return lambda: update_policy(tracker, policy, batch, optimizer, preset.grad_clip_norm, accelerator)


def interleaved_seconds(fns: dict[str, Callable[[], object]], rounds: int, block: int, warmup: int) -> dict:
    """Seconds per call of each function, measured round-robin: `rounds` x (`block` calls of each in turn).

    Interleaving spreads background load evenly over the variants, so their ratios stay comparable.
    """
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            for _ in range(block):
                start = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - start)
    return times


def quantiles(values: list[float]) -> dict[str, float]:
    """Median, p10 and p90 of `values`."""
    deciles = statistics.quantiles(values, n=10, method="inclusive") if len(values) > 1 else [values[0]] * 9
    return {"median": statistics.median(values), "p10": deciles[0], "p90": deciles[-1]}


def machine_info() -> dict:
    """Command, machine, torch version, threads and load average, for the result files."""
    return {
        "command": shlex.join([".venv/bin/python", _relative(sys.argv[0]), *sys.argv[1:]]),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, {_cpu_model()}",
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "load_average_at_end": os.getloadavg(),
    }


def _relative(path: str) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return path


def _cpu_model() -> str:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.platform()
    return next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "unknown CPU")


def write_results(out_dir: Path, name: str, payload: dict, title: str, body: str, note: str = "") -> None:
    """Writes `<name>.json` (machine info + payload) and `<name>.md` (title, machine info, `note`, then `body`)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    info = machine_info()
    (out_dir / f"{name}.json").write_text(json.dumps({**info, "note": note, **payload}, indent=2) + "\n")
    load = ", ".join(f"{x:.2f}" for x in info["load_average_at_end"])
    header = (
        f"Command: `{info['command']}`  \nMachine: {info['machine']}; torch {info['torch']}, "
        f"{info['torch_threads']} threads; load average (1/5/15 min) at the end: {load}.\n\n"
    )
    (out_dir / f"{name}.md").write_text(f"# {title}\n\n{header}" + (f"{note}\n\n" if note else "") + body)


def markdown_table(headers: list[str], rows: list[list]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"
