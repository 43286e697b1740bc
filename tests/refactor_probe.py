"""Records what the policy computes for fixed seeds, for tests/test_refactor_equality.py.

Run as `python tests/refactor_probe.py OUT.pt WORKDIR` with one version of `lerobot_contrastive` first on
`sys.path` (PYTHONPATH): writes OUT.pt, a dict of tensors named `<case>/<what>`: the losses and every logged term,
the gradient of every trained parameter (in the order of `get_optim_params()`, named without the `model.` prefix of
the state dict), the same after one AdamW step and `update()`, sampled chunks (`predict_action_chunk`, and
`select_action` over more than one chunk) in eval mode with N = 1 and N = 4 candidates, the tensors of the saved
checkpoint and inference export, the chunks of policies loaded back from them, and the loss and gradients of an
exported student trained further. Uses only what every version
has: the policy class and its config, forward / backward / update, predict_action_chunk / select_action,
save_pretrained / from_pretrained and `checkpointing.inference_export`.
"""

import json
import sys
from pathlib import Path

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from safetensors.torch import load_file

import lerobot_contrastive
from lerobot_contrastive.policy import checkpointing
from lerobot_contrastive.policy.configuration_contrastive_consistency import (
    ContrastiveConfig,
    ContrastiveConsistencyConfig,
    DecodingConfig,
)
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy

STATE_DIM, ENV_DIM, ACTION_DIM, BATCH = 2, 16, 2, 6
TEACHERS = {
    # Same-state negatives: a bad row's push over batch negatives no longer moves the other chunks (on purpose,
    # tests/test_minority_good.py), and noised negatives keep the rest of the binary contrast comparable.
    "teacher_binary_generator": {"mode": "binary", "contrastive": {"negatives": "noised"}},
    "teacher_binary_critic": {"mode": "binary", "contrastive": {"contrast": "critic", "critic_sampled_negatives": 2}},
    "teacher_guidance": {"mode": "binary", "contrastive": {"guidance_weight": 1.0, "negatives": "noised"}},
    # quality_weighted_loss is left out: its weights are normalised by their batch mean since the move (a change of
    # behaviour on purpose, tests/test_losses.py). The critic is left out of the continuous case: its push over the
    # batch changed on purpose (tests/test_minority_good.py).
    "teacher_continuous_noised": {
        "mode": "continuous", "score": "generator", "contrastive": {"negatives": "noised", "generator_negatives": 2},
    },
    # The frozen reference is snapshot after the first update, so the second forward trains the contrast.
    "teacher_infonce_frozen": {"mode": "infonce", "contrastive": {"reference_warmup_steps": 1}},
}  # fmt: skip
# Students, each of the saved checkpoint of a teacher above. A student now distils its "good" map on every sample,
# whatever its label, and a guided student's DSM regresses onto the guided teacher (on purpose,
# tests/test_minority_good.py): the binary student is probed on good labels without dropout, where that is what it
# did before, and the guided student with its own contrast is left out.
STUDENTS = {
    "distill_binary": ("teacher_binary_generator", {"mode": "binary", "contrastive": {"label_dropout": 0.0}}),
    "distill_infonce_frozen": ("teacher_infonce_frozen", {"mode": "infonce"}),
}  # fmt: skip
# Cases trained on a batch labelled all good: with bad rows, the critic's push over the batch changed on purpose.
ALL_GOOD = {"teacher_binary_critic", "distill_binary"}


def config(stage: str, mode: str, score: str | None = None, contrastive: dict | None = None, **kwargs):
    inputs = {"observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
              "observation.environment_state": PolicyFeature(FeatureType.ENV, (ENV_DIM,))}  # fmt: skip
    return ContrastiveConsistencyConfig(
        input_features=inputs, output_features={"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
        device="cpu", stage=stage, down_dims=(16, 32), diffusion_step_embed_dim=16, n_groups=4,
        noise_samples_per_item=2, teacher_inference_steps=3,
        contrastive=ContrastiveConfig(mode=mode, critic_hidden_dims=(32,), **(contrastive or {})),
        decoding=DecodingConfig(num_candidates=4, score=score), **kwargs,
    )  # fmt: skip


def batch(all_good: bool = False) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {
        "observation.state": torch.rand(BATCH, 2, STATE_DIM, generator=g) * 2 - 1,
        "observation.environment_state": torch.rand(BATCH, 2, ENV_DIM, generator=g) * 2 - 1,
        "action": torch.rand(BATCH, 16, ACTION_DIM, generator=g) * 2 - 1,
        "quality.label": torch.ones(BATCH) if all_good else (torch.arange(BATCH) % 2).float(),
        "quality.score": torch.linspace(0, 1, BATCH),
        "quality.strength": torch.linspace(1, 0, BATCH),
    }


def name(key: str) -> str:
    return key.removeprefix("model.")


def record_training(policy, out: dict, case: str, step: str, seed: int) -> None:
    """Loss, logged terms and gradients of one forward / backward at `seed`."""
    policy.train()
    names = {id(p): name(n) for n, p in policy.named_parameters()}
    policy.zero_grad(set_to_none=True)
    torch.manual_seed(seed)
    loss, logs = policy.forward(batch(all_good=case.split("/")[0] in ALL_GOOD))
    loss.backward()
    out[f"{case}/{step}/loss"] = loss.detach()
    for key, value in logs.items():
        out[f"{case}/{step}/log/{key}"] = torch.tensor(value, dtype=torch.float64)
    for i, p in enumerate(policy.get_optim_params()):
        out[f"{case}/{step}/grad/{i:03d}/{names[id(p)]}"] = (
            torch.zeros(0) if p.grad is None else p.grad.detach().clone()
        )


def record_chunks(policy, out: dict, case: str, seed: int, counts: tuple[int, ...] = (1, 4)) -> None:
    """predict_action_chunk and select_action in eval mode with N = 1 and N = 4 candidates (`counts`)."""
    policy.eval()
    data = batch()
    observation = {k: v for k, v in data.items() if k.startswith("observation")}
    for n in counts:
        policy.config.decoding.num_candidates = n
        policy.reset()
        torch.manual_seed(seed + n)
        out[f"{case}/chunk/N{n}"] = policy.predict_action_chunk(observation)
        policy.reset()
        torch.manual_seed(seed + 10 + n)
        actions = [policy.select_action({k: v[:, -1] + 0.01 * t for k, v in observation.items()})
                   for t in range(policy.config.n_action_steps + 2)]  # fmt: skip
        out[f"{case}/select_action/N{n}"] = torch.stack(actions)
    policy.config.decoding.num_candidates = 4


# Config fields added after the refactor, with the value that leaves behaviour as before: the saved config.json of
# the current version drops them at that value, so both versions' files compare (a probe case never sets them).
NEW_FIELDS = {("contrastive", "good_batch_fraction"): 0.0, ("contrastive", "ambient_sigmas"): "masked",
              ("contrastive", "good_batch_adds_good_share"): False, ("contrastive", "ambient_guidance"): False}


def record_saved(folder: Path, out: dict, key: str) -> None:
    for tensor_name, value in load_file(folder / "model.safetensors").items():
        out[f"{key}/tensor/{name(tensor_name)}"] = value
    saved = json.loads((folder / "config.json").read_text())
    for (section, field), unchanged in NEW_FIELDS.items():
        if saved.get(section, {}).get(field, unchanged) == unchanged:
            saved.get(section, {}).pop(field, None)
    if saved.get("teacher_path"):  # each run writes its teachers into a folder of its own
        saved["teacher_path"] = Path(saved["teacher_path"]).name
    out[f"{key}/config.json"] = torch.tensor(list(json.dumps(saved, sort_keys=True).encode()), dtype=torch.uint8)


def train_and_record(policy, out: dict, case: str) -> None:
    record_training(policy, out, case, "step0", seed=1)
    torch.optim.AdamW(policy.get_optim_params(), lr=1e-3).step()
    policy.update()
    record_training(policy, out, case, "step1", seed=2)
    record_chunks(policy, out, case, seed=100)


def main(out_file: str, workdir: str) -> None:
    torch.set_num_threads(1)
    work = Path(workdir)
    out: dict[str, torch.Tensor] = {}
    for case, kwargs in TEACHERS.items():
        torch.manual_seed(0)
        policy = ContrastiveConsistencyPolicy(config("teacher", **kwargs))
        train_and_record(policy, out, case)
        policy.save_pretrained(work / case)
        record_saved(work / case, out, f"{case}/checkpoint")
    # A checkpoint loaded back (the students below read the other teachers' checkpoints).
    loaded = ContrastiveConsistencyPolicy.from_pretrained(work / "teacher_binary_generator")
    record_chunks(loaded, out, "teacher_binary_generator/loaded", seed=200, counts=(4,))
    for case, (teacher, kwargs) in STUDENTS.items():
        torch.manual_seed(0)
        policy = ContrastiveConsistencyPolicy(config("distill", teacher_path=str(work / teacher), **kwargs))
        train_and_record(policy, out, case)
        policy.save_pretrained(work / case)
        record_saved(work / case, out, f"{case}/checkpoint")
        with checkpointing.inference_export():
            policy.save_pretrained(work / f"{case}_export")
        record_saved(work / f"{case}_export", out, f"{case}/export")
        exported = ContrastiveConsistencyPolicy.from_pretrained(work / f"{case}_export")
        record_chunks(exported, out, f"{case}/exported", seed=200, counts=(4,))
        record_training(exported, out, f"{case}/exported", "step0", seed=3)  # reads a missing teacher first
    torch.save(out, out_file)
    print(json.dumps({"package": str(Path(lerobot_contrastive.__file__).resolve().parent), "tensors": len(out)}))


if __name__ == "__main__":
    main(*sys.argv[1:])
