"""What a saved `contrastive_consistency` model holds, and where a model folder comes from (local or Hub).

A local checkpoint (`lerobot-train`'s `checkpoints/<step>/pretrained_model`) holds everything `--resume` needs:
the online generator, its EMA, the critic and, in distillation, the frozen teacher. A pushed model (LeRobot's
`push_model_to_hub`, `policy.push_to_hub`) is an *inference export*: the EMA generator, the critic (if any) and
the reference of the generator's contrast when decoding needs it, which is all that sampling and contrastive
decoding read. Loading an export copies the EMA into the online generator
(so it can be fine-tuned) and leaves the distillation teacher to be read from `teacher_path` when training
starts (`ContrastiveConsistencyPolicy.train`).
"""

import contextlib
import contextvars
from collections.abc import Iterator
from pathlib import Path

from huggingface_hub import snapshot_download
from huggingface_hub.errors import HFValidationError, HfHubHTTPError, LocalEntryNotFoundError
from huggingface_hub.utils import validate_repo_id
from safetensors import safe_open
from torch import Tensor

# State-dict prefixes that only training reads: the online generator (inference samples with the EMA) and the
# frozen distillation teacher.
TRAINING_ONLY_PREFIXES = ("generator.", "teacher.")
MODEL_FILES = ["config.json", "model.safetensors"]

_EXPORTING = contextvars.ContextVar("inference_export", default=False)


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


def inference_state(state: dict[str, Tensor], keep_teacher: bool = False) -> dict[str, Tensor]:
    """`state` without the training-only tensors (the EMA generator, critic, reference and buffers remain); the
    teacher stays when contrastive decoding reads it (`keep_teacher`, a student whose reference is its teacher)."""
    dropped = tuple(p for p in TRAINING_ONLY_PREFIXES if not (keep_teacher and p == "teacher."))
    return {k: v.contiguous() for k, v in state.items() if not k.startswith(dropped)}


def is_inference_export(model_file: str | Path) -> bool:
    """True when a `model.safetensors` holds no online generator (an inference export, not a checkpoint)."""
    with safe_open(str(model_file), framework="pt") as f:
        return not any(key.startswith("generator.") for key in f.keys())


def check_export_keys(missing: list[str], unexpected: list[str], model_file: str | Path) -> None:
    """Loading an export may only miss the training-only tensors."""
    other = [k for k in missing if not k.startswith(TRAINING_ONLY_PREFIXES)]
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
