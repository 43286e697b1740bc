"""Diffusion Policy Push-T zarr -> LeRobotDataset v3.0 in the feature schemas of the hub's Push-T datasets.

Feature layout follows LeRobot's own Push-T port script (examples/port_datasets/pusht_zarr.py):
`observation.state` = agent (x, y) px, `action` = agent target (x, y) px, `next.reward` / `next.success`
from the goal coverage of the NEXT frame (the last frame uses its own), `next.done` (True on the last frame).
Schemas:
  keypoints  `lerobot/pusht_keypoints`: plus `observation.environment_state` = gym-pusht's 8 block keypoints
             (16,) px, and the exact 5-D simulator state under `simulator.state` (not an `observation.*` key,
             so LeRobot policies never take it as an input);
  image      `lerobot/pusht_image`: plus `observation.image`, the 96x96 RGB frame stored as PNG; no block
             pose at all, as on the hub;
  video      `lerobot/pusht`: the same with `observation.image` stored as an AV1 video.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from unittest import mock

import numpy as np
from lerobot.datasets import dataset_writer
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from tqdm import tqdm

from lerobot_contrastive.pusht import (
    SUCCESS_COVERAGE,
    block_keypoints,
    block_pose_from_keypoints,
    goal_coverage,
    reward_from_coverage,
)

if TYPE_CHECKING:
    import zarr

FPS = 10
ROBOT_TYPE = "2d pointer"  # as LeRobot's Push-T port
PUSHT_TASK = "Push the T-shaped block onto the T-shaped target."
STATE_NAMES = ["agent_x", "agent_y", "block_x", "block_y", "block_angle"]
IMAGE_KEY = "observation.image"
SIM_STATE_KEY = "simulator.state"

PUSHT_FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (2,), "names": {"axes": ["x", "y"]}},
    "observation.environment_state": {"dtype": "float32", "shape": (16,), "names": ["keypoints"]},
    "action": {"dtype": "float32", "shape": (2,), "names": {"axes": ["x", "y"]}},
    "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
    "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    SIM_STATE_KEY: {"dtype": "float32", "shape": (5,), "names": STATE_NAMES},
}
SCHEMAS = ("keypoints", "image", "video")
# The hub's lerobot/pusht and lerobot/pusht_image (meta/info.json, codebase v3.0): only these frame features.
_MOTORS = {"motors": ["motor_0", "motor_1"]}
HUB_IMAGE_FEATURES = {
    IMAGE_KEY: {"dtype": "image", "shape": (96, 96, 3), "names": ["height", "width", "channel"]},
    "observation.state": {"dtype": "float32", "shape": (2,), "names": _MOTORS},
    "action": {"dtype": "float32", "shape": (2,), "names": _MOTORS},
    "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
    "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    "next.success": {"dtype": "bool", "shape": (1,), "names": None},
}
HUB_IMAGE_ROBOT_TYPE = "unknown"


def schema_features(schema: str) -> dict:
    """The frame features of `schema` (one of SCHEMAS)."""
    if schema not in SCHEMAS:
        raise ValueError(f"schema must be one of {SCHEMAS}, got {schema!r}")
    if schema == "keypoints":
        return dict(PUSHT_FEATURES)
    image = dict(HUB_IMAGE_FEATURES[IMAGE_KEY], dtype=schema)
    return {**HUB_IMAGE_FEATURES, IMAGE_KEY: image}


@dataclass
class Episode:
    """One demonstration at 10 Hz: states (T, 5) px/rad, actions (T, 2) px, images (T, 96, 96, 3) uint8 or None."""

    states: np.ndarray
    actions: np.ndarray
    images: np.ndarray | None = None


def _unreadable(what: str, error: Exception) -> ValueError:
    return ValueError(f"cannot read {what}: {type(error).__name__}: {error}")


def _open_zarr_group(zarr_path: Path) -> zarr.Group:
    """The store's root group; a broken or missing `.zgroup` / `.zattrs` is a ValueError naming them."""
    import zarr  # here, not at the top: every LeRobot process imports this module's constants (~0.2 s saved)

    try:
        return zarr.open_group(str(zarr_path), mode="r", zarr_format=2)
    except Exception as e:  # JSONDecodeError, GroupNotFoundError, ...: zarr does not say which file
        raise _unreadable(f"{zarr_path} as a zarr v2 group (its .zgroup / .zattrs metadata)", e) from e


def _read_array(root: zarr.Group, zarr_path: Path, name: str, selection: slice = slice(None)) -> np.ndarray:
    """`root[name][selection]`; broken metadata (`.zarray`) or chunks are a ValueError naming the array."""
    try:
        return root[name][selection]
    except Exception as e:  # JSONDecodeError, codec RuntimeError, OSError, ...
        raise _unreadable(f"array '{name}' of {zarr_path} (folder {zarr_path / name})", e) from e


def read_zarr_episodes(zarr_path, episodes: Sequence[int] | None = None, images: bool = False) -> list[Episode]:
    """Read episodes (all when `episodes` is None) of a Diffusion Policy replay zarr (v2 store)."""
    zarr_path = Path(zarr_path)
    if not zarr_path.exists():
        raise FileNotFoundError(f"zarr store not found: {zarr_path}")
    root = _open_zarr_group(zarr_path)
    needed = ["data/state", "data/action", "meta/episode_ends"] + (["data/img"] if images else [])
    for name in needed:
        if not (zarr_path / name).is_dir():
            raise KeyError(f"{zarr_path} has no array '{name}' (needed: {needed})")
    ends = np.asarray(_read_array(root, zarr_path, "meta/episode_ends"), dtype=np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    indices = range(len(ends)) if episodes is None else list(episodes)
    bad = [i for i in indices if not 0 <= i < len(ends)]
    if bad:
        raise IndexError(f"episode indices {bad} out of range: {zarr_path} has {len(ends)} episodes")
    states, actions = _read_array(root, zarr_path, "data/state"), _read_array(root, zarr_path, "data/action")
    out = []
    for i in indices:
        sl = slice(starts[i], ends[i])
        ep_states = np.asarray(states[sl], dtype=np.float32)
        if not np.isfinite(ep_states).all():
            raise ValueError(f"episode {i} of {zarr_path} has NaN/inf states")
        ep_images = np.asarray(_read_array(root, zarr_path, "data/img", sl)).astype(np.uint8) if images else None
        out.append(Episode(ep_states, np.asarray(actions[sl], dtype=np.float32), ep_images))
    return out


def _extra_feature_spec(name: str, values: list[np.ndarray]) -> dict:
    first = np.asarray(values[0])
    dtype = "bool" if first.dtype == bool else "int64" if np.issubdtype(first.dtype, np.integer) else "float32"
    shape = first.shape[1:] or (1,)
    return {"dtype": dtype, "shape": tuple(shape), "names": None}


def write_pusht_dataset(
    episodes: Sequence[Episode],
    repo_id: str,
    root,
    schema: str = "keypoints",
    push_to_hub: bool = False,
    extra_frame_features: dict[str, list[np.ndarray]] | None = None,
    meta_json: dict[str, object] | None = None,
) -> LeRobotDataset:
    """Write `episodes` as a LeRobotDataset v3.0 at `root` (must not exist) and return it loaded from disk.

    extra_frame_features: feature name -> one array per episode, shape (T,) or (T, d), dtype bool/int/float
    (e.g. {"quality.corrupted": [np.full(T, flag) ...]}); stored as extra per-frame columns.
    meta_json: file name -> JSON-serialisable object, written into the dataset's `meta/` folder.
    The dataset is built in a temporary sibling folder and renamed into place only when complete.
    schema: "keypoints", or "image" / "video" (`observation.image` as PNG frames / AV1 video, with the
    hub's lerobot/pusht_image / lerobot/pusht features; episodes must carry images).
    """
    root = Path(root)
    if root.exists():
        raise FileExistsError(f"refusing to overwrite existing dataset folder {root}")
    extra = extra_frame_features or {}
    for name, values in extra.items():
        if len(values) != len(episodes):
            raise ValueError(f"extra feature '{name}' has {len(values)} episodes, expected {len(episodes)}")
    features = schema_features(schema)
    if IMAGE_KEY in features and any(ep.images is None for ep in episodes):
        raise ValueError(f"schema={schema} stores images but some episodes carry none")
    features.update({name: _extra_feature_spec(name, values) for name, values in extra.items()})

    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = root.parent / f".{root.name}.tmp-{uuid.uuid4().hex[:8]}"
    # LeRobot 0.6.1 runs `embed_images` (a per-row `datasets.map`, ~3 ms/frame) on every saved episode,
    # even without image features, where it is a no-op; skipping it then makes the 206-episode import
    # ~4x faster. With PNG images it is needed and left alone.
    skip_embed = (
        mock.patch.object(dataset_writer, "embed_images", lambda d: d)
        if schema != "image"
        else contextlib.nullcontext()
    )
    try:
        ds = LeRobotDataset.create(
            repo_id=repo_id,
            fps=FPS,
            features=features,
            root=tmp,
            robot_type=ROBOT_TYPE if schema == "keypoints" else HUB_IMAGE_ROBOT_TYPE,
            use_videos=schema == "video",
            image_writer_threads=0 if schema == "keypoints" else 2,
        )
        with skip_embed:
            for ep_index, ep in enumerate(tqdm(episodes, desc="writing episodes", unit="ep")):
                _add_episode(ds, ep, {name: np.asarray(v[ep_index]) for name, v in extra.items()}, features)
                ds.save_episode()
            ds.finalize()
        for name, obj in (meta_json or {}).items():
            (tmp / "meta" / name).write_text(json.dumps(obj, indent=2))
        tmp.rename(root)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    dataset = LeRobotDataset(repo_id, root=root)
    if push_to_hub:
        dataset.push_to_hub()
    return dataset


def _add_episode(ds: LeRobotDataset, ep: Episode, extra: dict[str, np.ndarray], features: dict) -> None:
    states = np.asarray(ep.states, dtype=np.float32)
    n = len(states)
    keypoints = block_keypoints(states[:, 2:]).reshape(n, 16).astype(np.float32)
    coverage = goal_coverage(states[:, 2:])
    nxt = np.minimum(np.arange(n) + 1, n - 1)  # shift by +1 until the last frame, as LeRobot's port
    reward = reward_from_coverage(coverage[nxt]).astype(np.float32)
    success = coverage[nxt] > SUCCESS_COVERAGE
    for t in range(n):
        frame = {
            "observation.state": states[t, :2],
            "action": np.asarray(ep.actions[t], dtype=np.float32),
            "next.reward": reward[t : t + 1],
            "next.done": np.array([t == n - 1]),
            "next.success": success[t : t + 1],
            "task": PUSHT_TASK,
        }
        if "observation.environment_state" in features:
            frame["observation.environment_state"] = keypoints[t]
            frame[SIM_STATE_KEY] = states[t]
        if IMAGE_KEY in features:
            frame[IMAGE_KEY] = ep.images[t]
        for name, values in extra.items():
            frame[name] = values[t].reshape(features[name]["shape"]).astype(np.dtype(features[name]["dtype"]))
        ds.add_frame(frame)


def import_zarr(
    zarr_path,
    repo_id: str,
    root,
    episodes: Sequence[int] | None = None,
    schema: str = "keypoints",
    push_to_hub: bool = False,
) -> LeRobotDataset:
    """Read the zarr and write it as a LeRobotDataset at `root` (see `write_pusht_dataset`)."""
    eps = read_zarr_episodes(zarr_path, episodes=episodes, images=schema != "keypoints")
    return write_pusht_dataset(eps, repo_id, root, schema=schema, push_to_hub=push_to_hub)


def read_dataset_episodes(root, repo_id: str) -> list[Episode]:
    """Episodes (images=None) of a Push-T LeRobotDataset at `root`.

    States come from `simulator.state` when present, otherwise from the agent position plus the
    block pose fitted to the 8 keypoints (`block_pose_from_keypoints`).
    """
    ds = LeRobotDataset(repo_id, root=root)
    cols = ["episode_index", "observation.state", "observation.environment_state", "action"]
    has_sim = SIM_STATE_KEY in ds.meta.features
    hf = ds.hf_dataset.select_columns(cols + ([SIM_STATE_KEY] if has_sim else [])).with_format("numpy")
    data = hf[:]
    ep_index = np.asarray(data["episode_index"])
    if has_sim:
        states = np.stack(data[SIM_STATE_KEY])
    else:
        pose = block_pose_from_keypoints(np.stack(data["observation.environment_state"]))
        states = np.concatenate([np.stack(data["observation.state"]), pose], axis=1)
    actions = np.stack(data["action"])
    return [
        Episode(states[ep_index == e].astype(np.float32), actions[ep_index == e].astype(np.float32))
        for e in np.unique(ep_index)
    ]
