"""What a saved `contrastive_consistency` model holds, where a model folder comes from (local or Hub), and how a
student reads its teacher.

A local checkpoint (`lerobot-train`'s `checkpoints/<step>/pretrained_model`) holds everything `--resume` needs:
the online generator, its EMA, the critic and, in distillation, the frozen teacher. A pushed model (LeRobot's
`push_model_to_hub`, `policy.push_to_hub`) is an *inference export*: what sampling and contrastive decoding read
(the EMA generator and observation encoder, the critic if any, the contrast's reference when decoding needs it);
`training_only_prefixes` names the rest. Loading an export copies the EMA into the online generator (so it can be
fine-tuned) and leaves the distillation teacher to be read from `teacher_path` when training starts
(`load_pending_teacher`, called by the policy's `train`).

The frozen teacher of a distill run is read from `teacher_path` when the policy is built for training
(`load_teacher`); when a distill checkpoint is loaded (eval, resume; within `loading_checkpoint()`) its teacher
weights come from the checkpoint itself, so `teacher_path` need not exist any more (e.g. on another machine).

LeRobot's config loads (`PreTrainedConfig.from_pretrained`) leave the merged config behind in the temp folder
(docs/upstream.md); the plugin's own loads (the policy's `from_pretrained`, the teacher's config) run within
`private_tempdir()`, which removes it. A failed Hub push of lerobot-train's model is one line that says where the
complete local checkpoint is and how to push it again (`push_failed`).

The policy's weights sit under `model.` (`ContrastiveConsistencyPolicy.model`, policy/model.py) in every state dict.
The functions here are what the policy's LeRobot hooks (`__init__`, `from_pretrained`, `_save_pretrained`,
`_load_as_safetensor`, the Hub pushes, `train`) call.
"""

import contextlib
import contextvars
import logging
import shutil
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import torch
from huggingface_hub import snapshot_download
from huggingface_hub.errors import HFValidationError, HfHubHTTPError, LocalEntryNotFoundError
from huggingface_hub.utils import validate_repo_id
from lerobot.configs import PreTrainedConfig
from lerobot.utils.constants import CHECKPOINTS_DIR, LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR
from lerobot.utils.device_utils import resolve_safetensors_device
from safetensors import safe_open
from safetensors.torch import load_file, load_model as load_model_as_safetensor
from torch import Tensor

from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.scoring_choice import scoring_choice

MODEL_FILES = ["config.json", "model.safetensors"]
# The policy attribute that holds the model: the first component of every state-dict key.
MODEL = "model."
# Teacher config fields that must equal the student's for the weights to transfer.
ARCHITECTURE_FIELDS = (
    "n_obs_steps", "horizon", "down_dims", "kernel_size", "n_groups", "diffusion_step_embed_dim",
    "use_film_scale_modulation", "sigma_min", "sigma_max", "sigma_data", "vision_backbone", "crop_shape",
    "use_group_norm", "spatial_softmax_num_keypoints", "use_separate_rgb_encoder_per_camera",
)  # fmt: skip

_EXPORTING = contextvars.ContextVar("inference_export", default=False)
_LOADING_CHECKPOINT = contextvars.ContextVar("loading_checkpoint", default=False)


# ------------------------------------------------------------------------------------------ what is being done
@contextlib.contextmanager
def inference_export() -> Iterator[None]:
    """Within this block the policy's `save_pretrained` writes an inference export instead of a checkpoint."""
    token = _EXPORTING.set(True)
    try:
        yield
    finally:
        _EXPORTING.reset(token)


def exporting() -> bool:
    return _EXPORTING.get()


@contextlib.contextmanager
def loading_checkpoint() -> Iterator[None]:
    """Within this block a policy is built as a checkpoint load builds it: no pretrained backbone weights and no
    teacher read from `teacher_path` (the checkpoint's weights replace them)."""
    token = _LOADING_CHECKPOINT.set(True)
    try:
        yield
    finally:
        _LOADING_CHECKPOINT.reset(token)


def is_loading_checkpoint() -> bool:
    return _LOADING_CHECKPOINT.get()


# `tempfile.tempdir` is process-wide: one swap at a time (loads in several threads of one process, as the grid
# runner's jobs, would otherwise nest one folder in another and remove it under the other's feet).
_TEMPDIR_LOCK = threading.RLock()


@contextlib.contextmanager
def private_tempdir() -> Iterator[None]:
    """Within this block `tempfile` creates its files (LeRobot's config loads: a `NamedTemporaryFile(delete=False)`
    each, never removed) in a private folder of the temp folder, removed at the end with what it holds, so the temp
    folder is left as it was found. Such blocks run one at a time in a process (a lock); a temp file that a thread
    outside any such block makes meanwhile goes to the private folder too (and is removed with it)."""
    with _TEMPDIR_LOCK:
        previous = tempfile.tempdir
        folder = tempfile.mkdtemp(prefix="lerobot_contrastive_")
        tempfile.tempdir = folder
        try:
            yield
        finally:
            tempfile.tempdir = previous
            shutil.rmtree(folder, ignore_errors=True)


# ------------------------------------------------------------------------------------------ saving and loading
def training_only_prefixes(config: ContrastiveConsistencyConfig) -> tuple[str, ...]:
    """State-dict prefixes that inference never reads: the online generator (sampling uses the EMA), the online
    observation encoder of a teacher (its EMA encodes), and the frozen teacher unless decoding reads it."""
    prefixes = [f"{MODEL}generator."]
    if config.stage == "teacher":
        prefixes.append(f"{MODEL}observation_encoder.")
    if not scoring_choice(config).decodes_with_teacher:
        prefixes.append(f"{MODEL}teacher.")
    return tuple(prefixes)


def saved_state(policy: torch.nn.Module, state_dict: dict[str, Tensor] | None) -> dict[str, Tensor] | None:
    """What `_save_pretrained` writes: `state_dict` (None: the whole policy) as given for a checkpoint, or within
    `inference_export()` without the training-only tensors."""
    if not exporting():
        return state_dict
    state = policy.state_dict() if state_dict is None else state_dict
    return inference_state(state, training_only_prefixes(policy.config))


def inference_state(state: dict[str, Tensor], training_only: tuple[str, ...]) -> dict[str, Tensor]:
    """`state` without the tensors whose keys start with one of the `training_only` prefixes."""
    return {k: v.contiguous() for k, v in state.items() if not k.startswith(training_only)}


def is_inference_export(model_file: str | Path) -> bool:
    """True when a `model.safetensors` holds no online generator (an inference export, not a checkpoint)."""
    with safe_open(str(model_file), framework="pt") as f:
        return not any(key.startswith(f"{MODEL}generator.") for key in f.keys())


def load_inference_export(policy: torch.nn.Module, model_file: str, map_location: str) -> bool:
    """Loads an inference export into `policy`: its EMA also seeds the online generator (and a teacher's EMA
    encoder its online encoder). Returns True when the frozen teacher is missing and must be read from
    `teacher_path` before the policy trains (`load_pending_teacher`)."""
    missing, unexpected = load_model_as_safetensor(
        policy, model_file, strict=False, device=resolve_safetensors_device(map_location)
    )
    config = policy.config
    check_export_keys(missing, unexpected, training_only_prefixes(config), model_file)
    model = policy.model
    model.generator.load_state_dict(model.ema.state_dict())
    if config.stage == "teacher":
        model.observation_encoder.load_state_dict(model.ema_observation_encoder.state_dict())
    return config.stage == "distill" and not scoring_choice(config).decodes_with_teacher


def check_export_keys(
    missing: list[str], unexpected: list[str], training_only: tuple[str, ...], model_file: str | Path
) -> None:
    """Loading an export may only miss the training-only tensors."""
    other = [k for k in missing if not k.startswith(training_only)]
    if other or unexpected:
        raise ValueError(
            f"{model_file} does not match this policy's architecture: missing {other[:5]}, unexpected "
            f"{unexpected[:5]} (check down_dims, diffusion_step_embed_dim, contrastive.mode against its config.json)"
        )


def model_dir(path_or_repo_id: str) -> Path:
    """A local model folder, or the config and weights of a Hub model repo downloaded into the Hub cache."""
    path = Path(path_or_repo_id).expanduser()
    if path.is_dir():
        return path
    try:
        validate_repo_id(path_or_repo_id)
    except HFValidationError:
        raise ValueError(f"{path_or_repo_id} is neither a local folder nor a Hub repo id (`user/name`)") from None
    try:
        return Path(snapshot_download(path_or_repo_id, allow_patterns=MODEL_FILES))
    except (HfHubHTTPError, LocalEntryNotFoundError, OSError) as err:
        raise ValueError(
            f"no local folder {path_or_repo_id}, and no readable Hub model repo of that id "
            f"({type(err).__name__}: {str(err).splitlines()[0]})"
        ) from err


# Hub errors of a push: an HTTP error answer, a dropped or refused connection, an offline client.
HUB_ERRORS = (HfHubHTTPError, httpx.HTTPError, OSError)


def push_failed(repo_id: str | None, train_cfg, err: BaseException) -> RuntimeError:
    """The error of lerobot-train's failed model push (`--policy.push_to_hub=true`), on one line: the Hub's answer,
    where the run's last checkpoint is (lerobot-train saves it before pushing) and the command that pushes it."""
    reason = f"{type(err).__name__}: {(str(err).strip().splitlines() or [''])[0]}"
    local = Path(train_cfg.output_dir) / CHECKPOINTS_DIR / LAST_CHECKPOINT_LINK / PRETRAINED_MODEL_DIR
    if (local / "model.safetensors").exists():
        kept = (f"nothing is lost: the run's last checkpoint is complete in {local}; push it once the Hub answers "
                f"with `hf upload {repo_id} {local}` (the full checkpoint, which loads by repo id as the export does)")  # fmt: skip
    else:
        kept = f"no checkpoint was saved under {train_cfg.output_dir} (--save_checkpoint=false): run again to push"
    return RuntimeError(f"Pushing the policy to the Hub repo {repo_id} failed ({reason}); {kept}.")


# --------------------------------------------------------------------------------------------------- teacher
def load_teacher(model: torch.nn.Module, teacher_path: str | None) -> None:
    """Loads a distill model's frozen teacher and warm-starts the student, EMA target and critic from it."""
    weights = read_teacher(model.config, teacher_path)
    for module in (model.teacher, model.generator, model.ema):
        module.load_state_dict(weights["ema"])
    # The student sees through the teacher's (EMA) observation encoder, frozen, so its targets stay exact.
    model.observation_encoder.load_state_dict(weights["ema_observation_encoder"])
    # The EMA continues from the teacher's: its decay warm-up must not restart at 0.1 on trained weights.
    model.ema_updates.copy_(weights["ema_updates"])
    if model.critic is not None and weights["critic"]:
        model.critic.load_state_dict(weights["critic"])
    logging.info("Loaded teacher from %s", teacher_path)


def load_pending_teacher(model: torch.nn.Module, teacher_path: str | None) -> None:
    """The frozen teacher of a distill model loaded from an inference export, read before it trains."""
    model.teacher.load_state_dict(read_teacher(model.config, teacher_path)["ema"])
    logging.info("Loaded the frozen teacher of this inference export from %s", teacher_path)


def read_teacher(config: ContrastiveConsistencyConfig, teacher_path: str | None) -> dict:
    """The teacher at `teacher_path` (a local folder or Hub repo id), checked against the student's `config`: its
    EMA generator, EMA observation encoder and critic state dicts (keys "ema", "ema_observation_encoder",
    "critic") and its EMA update count ("ema_updates")."""
    if not teacher_path:
        raise ValueError(
            "`stage=distill` needs a trained teacher: pass `--policy.teacher_path=<teacher run>/checkpoints/"
            "last/pretrained_model` (made with `--policy.stage=teacher`) or the Hub repo id it was pushed to."
        )
    try:
        folder = model_dir(teacher_path)
        with private_tempdir():
            teacher_cfg = PreTrainedConfig.from_pretrained(folder)
        state = load_file(folder / "model.safetensors")
    except Exception as err:  # noqa: BLE001 - any failure here means "no loadable teacher"
        raise ValueError(f"No loadable teacher at `teacher_path={teacher_path}`: {err}") from err
    if not isinstance(teacher_cfg, ContrastiveConsistencyConfig) or teacher_cfg.stage != "teacher":
        raise ValueError(f"`teacher_path={teacher_path}` is not a contrastive_consistency teacher-stage checkpoint.")
    mismatches = [
        f"{name}: teacher {getattr(teacher_cfg, name)} vs student {getattr(config, name)}"
        for name in ARCHITECTURE_FIELDS
        if _comparable(getattr(teacher_cfg, name)) != _comparable(getattr(config, name))
    ]
    mismatches += condition_mismatches(teacher_cfg, config)
    ours = {**config.input_features, **config.output_features}
    theirs = {**teacher_cfg.input_features, **teacher_cfg.output_features}
    for key in sorted(ours.keys() | theirs.keys()):
        mine, other = (None if f.get(key) is None else tuple(f[key].shape) for f in (ours, theirs))
        if mine != other:
            mismatches.append(f"feature {key}: teacher {other} vs student {mine}")
    if mismatches:
        raise ValueError(
            f"Teacher at {teacher_path} does not match this policy: " + "; ".join(mismatches) + ". Distil from a "
            "teacher of this dataset's features and this run's architecture flags: train one with "
            "`--policy.stage=teacher` on it and pass `--policy.teacher_path=<that run>/checkpoints/last/pretrained_model`."
        )
    weights = {
        name: {k.removeprefix(f"{MODEL}{name}."): v for k, v in state.items() if k.startswith(f"{MODEL}{name}.")}
        for name in ("ema", "ema_observation_encoder", "critic")
    }
    return weights | {"ema_updates": state[f"{MODEL}ema_updates"]}


def condition_mismatches(teacher: ContrastiveConsistencyConfig, student: ContrastiveConsistencyConfig) -> list[str]:
    """Reasons the teacher's quality conditioning cannot feed the student's (empty when compatible)."""
    if teacher.uses_quality_condition != student.uses_quality_condition:
        return [
            f"quality conditioning: teacher {'on' if teacher.uses_quality_condition else 'off'} "
            f"(contrastive.mode={teacher.contrastive.mode}) vs student "
            f"{'on' if student.uses_quality_condition else 'off'} (contrastive.mode={student.contrastive.mode}); "
            "distil with the teacher's contrastive.mode and contrastive.label_conditioning"
        ]
    if not student.uses_quality_condition:
        return []
    if teacher.quality_feature != student.quality_feature:
        return [
            f"quality condition: teacher conditioned on {teacher.quality_feature} vs student on "
            f"{student.quality_feature}"
        ]
    if teacher.contrastive.guidance_weight != student.contrastive.guidance_weight:
        # The student carries the guidance of its CTM target: a forgotten flag would silently distil another policy.
        return [
            f"guidance: teacher contrastive.guidance_weight={teacher.contrastive.guidance_weight} vs student "
            f"{student.contrastive.guidance_weight}; distil with --policy.contrastive.guidance_weight="
            f"{teacher.contrastive.guidance_weight} (the teacher's), or train the teacher with the weight wanted"
        ]
    if teacher.guidance_sigma_bound != student.guidance_sigma_bound:
        # Under ambient_guidance the branches mean other data above ambient_sigma_min, and guidance stops there.
        return [
            f"ambient guidance: teacher contrastive.ambient_guidance={teacher.contrastive.ambient_guidance} "
            f"(ambient_sigma_min={teacher.guidance_sigma_bound}) vs student {student.contrastive.ambient_guidance} "
            f"(ambient_sigma_min={student.guidance_sigma_bound}); distil with the teacher's "
            "contrastive.ambient_guidance and ambient_sigma_min"
        ]
    return []


def _comparable(value):
    """Config values as compared between teacher and student: a list and a tuple of the same items are equal."""
    return tuple(value) if isinstance(value, list | tuple) else value
