"""configs/*.json: generated from variants.py, read by lerobot-train's own parser, and each trains a step."""

import json
import sys
from pathlib import Path

import pytest
from lerobot.configs import parser
from lerobot.configs.train import TrainPipelineConfig
from lerobot.scripts import lerobot_train

from lerobot_contrastive_harness.experiments.config_files import write
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy
from tests.test_lerobot_integration import annotated  # noqa: F401  (a fixture: the tiny annotated dataset)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
FILES = sorted(CONFIGS.glob("*.json"))
# Between them every key of every file (mode, good-only episodes, distill + teacher_path, cuda, diffusion); each
# parse builds lerobot-train's argparse help of every policy type (~1-3 s), and the slow test parses all files.
REPRESENTATIVE = ["pusht_cpu_b_binary_teacher", "pusht_cpu_b_diffusion", "pusht_gpu_b_good_only_distill",
                  "pusht_gpu_b_continuous_teacher"]  # fmt: skip
# The tiny dataset, one step, a small network: the files' own values decide everything else.
TINY = ["--steps=1", "--batch_size=4", "--num_workers=0", "--policy.device=cpu", "--policy.down_dims=[16,32]",
        "--policy.diffusion_step_embed_dim=16", "--policy.n_groups=4"]  # fmt: skip


def lerobot_train_argv(monkeypatch, *args: str) -> None:
    monkeypatch.setattr(sys, "argv", ["lerobot-train", *args])


@parser.wrap()
def parse(cfg: TrainPipelineConfig) -> TrainPipelineConfig:
    """lerobot-train's entry point up to the training loop: parser.wrap reads sys.argv, then `validate()`."""
    cfg.validate()
    return cfg


def leaves(tree: dict, prefix: str = ""):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def test_the_committed_files_are_what_the_generator_writes(tmp_path):
    generated = {path.name: path.read_text() for path in write(tmp_path, ["cpu", "gpu"])}
    assert generated == {path.name: path.read_text() for path in FILES}, (
        "configs/ is stale: python -m lerobot_contrastive_harness.experiments.config_files --out configs/"
    )
    names = set(generated)
    assert {"pusht_gpu_b_binary_teacher.json", "pusht_gpu_b_binary_distill.json", "pusht_cpu_b_diffusion.json",
            "pusht_cpu_b_good_only_teacher.json", "pusht_gpu_b_continuous_distill.json"} <= names  # fmt: skip


@pytest.mark.parametrize("name", REPRESENTATIVE)
def test_lerobot_train_parses_every_value_of_the_file(name, monkeypatch, tmp_path):
    path = CONFIGS / f"{name}.json"
    config = json.loads(path.read_text())
    good_only = isinstance(config["dataset"].get("episodes"), str)
    extra = ["--dataset.episodes=[0,2]"] if good_only else []
    lerobot_train_argv(monkeypatch, f"--config_path={path}", f"--output_dir={tmp_path / 'run'}", *extra)
    cfg = parse()
    encoded = cfg.to_dict()
    skip = {"output_dir", "dataset.episodes"} if good_only else {"output_dir"}  # replaced above
    for key, value in leaves(config):
        if key in skip or (key == "policy.device" and value == "cuda"):  # PreTrainedConfig: no CUDA here
            continue
        node = encoded
        for name in key.split("."):
            node = node[name]
        assert node == value, key
    assert cfg.optimizer.lr == config["policy"]["optimizer_lr"]  # the policy's preset, from the file's lr


def test_the_good_only_file_stops_lerobot_train_until_the_episodes_are_given(monkeypatch, capsys, tmp_path):
    lerobot_train_argv(monkeypatch, f"--config_path={CONFIGS / 'pusht_gpu_b_good_only_teacher.json'}")
    with pytest.raises(SystemExit):
        parse()
    err = capsys.readouterr().err
    assert "dataset.episodes" in err and "good_episodes.json" in err


def train(monkeypatch, path: Path, dataset: Path, out: Path, *extra: str) -> Path:
    """One lerobot-train run (the console script's own `train`, argv as on the command line); its checkpoint."""
    lerobot_train_argv(monkeypatch, f"--config_path={path}", "--dataset.repo_id=local/sim_annotated",
                       f"--dataset.root={dataset}", f"--output_dir={out}", *TINY, *extra)  # fmt: skip
    lerobot_train.train()
    return out / "checkpoints/last/pretrained_model"


# Every run of the cpu profile, and one of the gpu profile (its files differ from the cpu ones only in values,
# which the parse test reads back): the suite's time goes to training, not to twins.
RUNS = sorted({p.stem.removesuffix("_teacher").removesuffix("_distill") for p in FILES if "_cpu_" in p.name})
RUNS.append("pusht_gpu_b_binary")


@pytest.mark.slow
@pytest.mark.parametrize("run", RUNS)
def test_each_file_trains_a_step(run, annotated, monkeypatch, tmp_path):  # noqa: F811
    """A variant's teacher file, then its distill file from that teacher; the diffusion peer's one file."""
    good = json.loads((annotated / "meta/quality/good_episodes.json").read_text())
    extra = [f"--dataset.episodes=[{','.join(map(str, good))}]"] if "good_only" in run else []
    if (CONFIGS / f"{run}.json").exists():  # diffusion
        model = train(monkeypatch, CONFIGS / f"{run}.json", annotated, tmp_path / "run", *extra)
        assert json.loads((model / "config.json").read_text())["type"] == "diffusion"
        return
    teacher = train(monkeypatch, CONFIGS / f"{run}_teacher.json", annotated, tmp_path / "teacher", *extra)
    config = json.loads((CONFIGS / f"{run}_teacher.json").read_text())["policy"]
    assert ContrastiveConsistencyPolicy.from_pretrained(teacher).config.contrastive.mode == config.get(
        "contrastive", {}
    ).get("mode", "off")
    if (CONFIGS / f"{run}_distill.json").exists():
        student = train(monkeypatch, CONFIGS / f"{run}_distill.json", annotated, tmp_path / "distill", *extra,
                        f"--policy.teacher_path={teacher}")  # fmt: skip
        assert ContrastiveConsistencyPolicy.from_pretrained(student).config.stage == "distill"
