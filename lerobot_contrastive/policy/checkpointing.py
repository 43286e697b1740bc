"""What a saved `contrastive_consistency` model holds, and where a model folder comes from (local or Hub).

A local checkpoint (`lerobot-train`'s `checkpoints/<step>/pretrained_model`) holds everything `--resume` needs:
the online generator, its EMA, the critic and, in distillation, the frozen teacher. A pushed model (LeRobot's
`push_model_to_hub`, `policy.push_to_hub`) is an *inference export*: what sampling and contrastive decoding read
(the EMA generator and observation encoder, the critic if any, the contrast's reference when decoding needs it);
the policy names the training-only prefixes (`ContrastiveConsistencyPolicy.training_only_prefixes`). Loading an export copies the EMA into the online generator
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


def inference_state(state: dict[str, Tensor], training_only: tuple[str, ...]) -> dict[str, Tensor]:
    """`state` without the tensors whose keys start with one of the `training_only` prefixes."""
    return {k: v.contiguous() for k, v in state.items() if not k.startswith(training_only)}


def is_inference_export(model_file: str | Path) -> bool:
    """True when a `model.safetensors` holds no online generator (an inference export, not a checkpoint)."""
    with safe_open(str(model_file), framework="pt") as f:
        return not any(key.startswith("generator.") for key in f.keys())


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
