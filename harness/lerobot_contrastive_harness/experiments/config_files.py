"""`lerobot-train --config_path` files of the comparison grid, written from the flags of `variants.train_command`.

One JSON file per profile, variant and stage (teacher; distill where the profile distils), plus LeRobot's own
`diffusion` policy trained with the same profile on the vanilla baseline's data (the peer baseline). A file
holds exactly the values the variant's command line sets, in the layout of the `train_config.json` that
lerobot-train writes; everything else takes lerobot-train's defaults. Paths are relative to the directory
`lerobot-train` runs in, in the layout of `examples/run_pusht_comparison.py --profile=<profile>`: the datasets
it makes under `outputs/cmp_<profile>/data/`, the runs under `outputs/cmp_<profile>/runs/<variant>/<stage>`.

    python -m lerobot_contrastive_harness.experiments.config_files --out configs/
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import draccus
import yaml
from lerobot.configs.train import TrainPipelineConfig
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig  # noqa: F401  (registers "diffusion")

import lerobot_contrastive.plugin  # noqa: F401  (registers the contrastive_consistency policy type with draccus)
from lerobot_contrastive_harness.experiments.variants import (
    PEER,
    PEER_BUDGET_OF,
    PROFILES,
    SETTING_B,
    Profile,
    Variant,
    peer_command,
    setting_a,
    train_command,
)

# good-only trains on the annotator's consensus-good episodes, known only once the dataset is annotated. The file
# holds this text in their place, so lerobot-train stops with it ("`dataset.episodes`: could not decode ...")
# until the list is given on the command line.
GOOD_EPISODES = (
    "pass --dataset.episodes=<the list in {root}/meta/quality/good_episodes.json>, "
    "written by lerobot-contrastive-annotate"
)


def variants() -> tuple[Variant, ...]:
    """The grid of `variants.command_sheet`: setting (b), and setting (a) with the binary mode."""
    return (*SETTING_B, *setting_a("binary"))


def _nest(items) -> dict:
    """(dotted path, value) pairs -> nested dicts: ("a.b", 1) -> {"a": {"b": 1}}."""
    tree = {}
    for path, value in items:
        *parents, leaf = path.split(".")
        node = tree
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = value
    return tree


def _field(obj, path: str):
    for name in path.split("."):
        obj = getattr(obj, name)
    return obj


def flags_to_config(flags: list[str]) -> dict:
    """`--a.b=value` flags -> {"a": {"b": value}}, each value typed by draccus into TrainPipelineConfig's field.

    The command-line strings are read as YAML (as draccus reads them) and decoded in one `draccus.decode`
    (lerobot-train's argparse route builds the help of every policy type, ~2 s per command);
    tests/test_config_files.py checks that lerobot-train's own parser reads the same values from each file.
    """
    pairs = [flag.removeprefix("--").split("=", 1) for flag in flags]
    cfg = draccus.decode(TrainPipelineConfig, _nest((path, yaml.safe_load(literal)) for path, literal in pairs))
    # PreTrainedConfig replaces a device this machine lacks (cuda on a CPU machine) by one it has: keep the flag.
    return _nest((path, literal if path == "policy.device" else draccus.encode(_field(cfg, path)))
                 for path, literal in pairs)  # fmt: skip


def config_files(profile: Profile) -> dict[str, dict]:
    """File name -> train config of every variant and stage, and of the diffusion peer, of one profile."""
    out = f"outputs/cmp_{profile.name}"
    files = {}
    for variant in variants():
        name, run_dir = variant.dataset, f"{out}/runs/{variant.name}"
        repo_id, root = f"local/cmp_{name}", f"{out}/data/{name}"
        for stage in ("teacher", "distill"):
            teacher = f"{run_dir}/teacher/checkpoints/last/pretrained_model" if stage == "distill" else None
            flags = train_command(variant, profile, repo_id, root, f"{run_dir}/{stage}", stage, teacher_path=teacher)
            config = flags_to_config(flags[1:])
            if variant.good_only:
                config["dataset"]["episodes"] = GOOD_EPISODES.format(root=root)
            files[f"pusht_{profile.name}_{variant.name}_{stage}.json"] = config
        if variant.name == PEER_BUDGET_OF:
            # The grid sets the peer's steps from the wall-clock time of this variant's training; a file can only
            # hold a step count, here the teacher's.
            flags = peer_command(profile, repo_id, root, f"{out}/runs/{PEER.name}", profile.teacher_steps)
            files[f"pusht_{profile.name}_{PEER.name}.json"] = flags_to_config(flags[1:])
    return files


def write(out: Path, profiles: list[str]) -> list[Path]:
    """Writes the files of `profiles` into `out` (replacing that profile's earlier files); returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in profiles:
        for stale in out.glob(f"pusht_{name}_*.json"):  # e.g. of a variant renamed since
            stale.unlink()
        for file_name, config in config_files(PROFILES[name]).items():
            path = out / file_name
            path.write_text(json.dumps(config, indent=4) + "\n")
            paths.append(path)
    return paths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("configs"))
    parser.add_argument("--profiles", nargs="+", default=["cpu", "gpu"], choices=sorted(PROFILES))
    args = parser.parse_args()
    for path in write(args.out, args.profiles):
        print(path)


if __name__ == "__main__":
    main()
