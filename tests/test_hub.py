"""Hub round trips through LeRobot's own code, against a fake Hub at the HTTP boundary (tests/fake_hub/server.py).

Datasets are pushed with `LeRobotDataset.push_to_hub` and loaded back by repo id with `LeRobotDataset(repo_id)`;
policies are pushed by `lerobot-train --policy.push_to_hub=true`, loaded by repo id, and used as a teacher.
"""

import os
from pathlib import Path

import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from safetensors import safe_open

from lerobot_contrastive.annotation.annotate import annotate_dataset
from lerobot_contrastive.data.simulated import simulate_episodes
from lerobot_contrastive.data.zarr_import import write_pusht_dataset
from tests.conftest import annotated_simulation
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy
from tests.fake_hub.server import FakeHub, install_client
from tests.policy_helpers import make_batch, make_config
from tests.test_lerobot_integration import BIN, SMALL
from tests.processes import run_command

REPO_ROOT = Path(__file__).resolve().parents[1]
FAKE_HUB = Path(__file__).parent / "fake_hub"  # its sitecustomize.py points a subprocess's client at the fake


@pytest.fixture(scope="module")
def hub():
    with FakeHub() as fake:
        yield fake


@pytest.fixture
def client(hub, monkeypatch, tmp_path):
    """This process's huggingface_hub and LeRobot caches pointed at the fake Hub and a fresh folder."""
    import lerobot.datasets.dataset_metadata as dataset_metadata
    import lerobot.datasets.lerobot_dataset as lerobot_dataset

    hub.patch_client(monkeypatch)
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hf_cache"))
    monkeypatch.setattr("huggingface_hub.constants.HF_HUB_CACHE", str(tmp_path / "hf_cache"))
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HOME", tmp_path / "lerobot_home")
    monkeypatch.setattr(dataset_metadata, "HF_LEROBOT_HUB_CACHE", tmp_path / "lerobot_home" / "hub")
    monkeypatch.setattr(lerobot_dataset, "HF_LEROBOT_HUB_CACHE", tmp_path / "lerobot_home" / "hub")
    yield hub
    install_client(None)


def run(script: str, *args: str, hub: FakeHub, home: Path, check: bool = True) -> str:
    """A console script talking to the fake Hub, with its own caches; returns stdout + stderr."""
    path = os.pathsep.join([str(FAKE_HUB), str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])
    env = (
        os.environ | hub.env() | {"PYTHONPATH": path, "HF_HOME": str(home / "hf"), "HF_LEROBOT_HOME": str(home / "lr")}
    )
    proc = run_command([str(BIN / script), *args], 300, env=env)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0 or not check, f"{script} failed:\n{output[-4000:]}"
    return output


def keys(model_file: Path | str) -> set[str]:
    with safe_open(str(model_file), framework="pt") as f:
        return set(f.keys())


def test_imported_and_annotated_datasets_round_trip_by_repo_id(client, tmp_path):
    write_pusht_dataset(simulate_episodes(3, 20, seed=0), "me/sim", tmp_path / "raw", push_to_hub=True)
    annotate_dataset("me/sim", tmp_path / "raw", "me/sim_annotated", tmp_path / "ann", push_to_hub=True)
    for repo_id in ("me/sim", "me/sim_annotated"):
        assert client.tags(repo_id, "dataset") == ["v3.0"]  # the codebase-version tag get_safe_version needs
        assert b"LeRobot" in client.files(repo_id, "dataset")["README.md"]  # the dataset card
    ds = LeRobotDataset("me/sim_annotated")  # no root: found on the Hub by repo id
    assert ds.root.is_relative_to(tmp_path / "lerobot_home") and ds.num_frames == 60
    assert b"consensus-annotation" in client.files("me/sim_annotated", "dataset")["README.md"]
    assert "quality.label" in ds.meta.features and ds[0]["quality.score"].dtype.is_floating_point
    assert not (tmp_path / "ann" / "README.md").exists()  # the pushed folder is left as it was


@pytest.mark.slow
def test_corrupted_dataset_pushed_by_the_console_script_loads_by_repo_id(client, tmp_path):
    write_pusht_dataset(simulate_episodes(2, 20, seed=1), "me/clean", tmp_path / "clean")
    run("lerobot-contrastive-corrupt", "--repo_id=me/clean", f"--root={tmp_path / 'clean'}",
        "--new_repo_id=me/noisy", f"--new_root={tmp_path / 'noisy'}", "--p=1.0", "--seed=0", "--push_to_hub=true",
        hub=client, home=tmp_path)  # fmt: skip
    assert client.tags("me/noisy", "dataset") == ["v3.0"]
    ds = LeRobotDataset("me/noisy")
    assert ds.num_frames == 40 and bool(ds[0]["quality.corrupted"].all())


@pytest.fixture(scope="module")
def annotated(tmp_path_factory) -> Path:
    return annotated_simulation(tmp_path_factory.mktemp("data"), 4, 40)


@pytest.fixture(scope="module")
def pushed(hub, annotated, tmp_path_factory) -> Path:
    """Teacher and distill runs of lerobot-train, each pushed; the student's teacher is read by repo id."""
    out = tmp_path_factory.mktemp("runs")
    common = ["--policy.type=contrastive_consistency", "--dataset.repo_id=local/sim_annotated",
              f"--dataset.root={annotated}", *SMALL, "--steps=2", "--save_freq=2",
              "--policy.contrastive.mode=binary", "--policy.push_to_hub=true"]  # fmt: skip
    run("lerobot-train", *common, f"--output_dir={out / 'teacher'}", "--policy.repo_id=me/teacher",
        hub=hub, home=out)  # fmt: skip
    # A student that trains its own f, so decoding does not read the teacher and the export drops it (the default
    # student keeps it: tests/test_policy.py::test_an_inference_export_keeps_the_teacher_only_when_decoding_reads_it).
    run("lerobot-train", *common, f"--output_dir={out / 'distill'}", "--policy.repo_id=me/student",
        "--policy.stage=distill", "--policy.teacher_path=me/teacher",
        "--policy.contrastive.distill_generator_weight=0.1", hub=hub, home=out)  # fmt: skip
    return out


@pytest.mark.slow
def test_pushed_models_hold_what_inference_needs_and_checkpoints_what_resume_needs(hub, pushed, client, tmp_path):
    for repo_id, run_dir in (("me/teacher", "teacher"), ("me/student", "distill")):
        files = hub.files(repo_id)
        assert {"config.json", "model.safetensors", "README.md", "train_config.json",
                "policy_preprocessor.json", "policy_postprocessor.json"} <= set(files)  # fmt: skip
        (tmp_path / repo_id).mkdir(parents=True)
        (tmp_path / repo_id / "model.safetensors").write_bytes(files["model.safetensors"])
        prefixes = {k.split(".")[1] for k in keys(tmp_path / repo_id / "model.safetensors")}  # after "model."
        assert prefixes == {"ema", "ema_updates"}  # no online generator, no frozen teacher (no critic by default)
        local = keys(pushed / run_dir / "checkpoints/last/pretrained_model/model.safetensors")
        expected = {"generator", "ema", "ema_updates"} | ({"teacher"} if run_dir == "distill" else set())
        assert {k.split(".")[1] for k in local} == expected

    student = ContrastiveConsistencyPolicy.from_pretrained("me/student")  # by repo id
    checkpoint = ContrastiveConsistencyPolicy.from_pretrained(pushed / "distill/checkpoints/last/pretrained_model")
    batch = {k: v for k, v in make_batch(2).items() if k.startswith("observation")}
    torch.manual_seed(3)
    expected = checkpoint.predict_action_chunk(batch)
    torch.manual_seed(3)
    assert torch.equal(student.predict_action_chunk(batch), expected)

    student.train()  # training the export further: its frozen teacher is read from teacher_path (a repo id)
    teacher = ContrastiveConsistencyPolicy.from_pretrained("me/teacher")
    for a, b in zip(student.model.teacher.state_dict().values(), teacher.model.ema.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(student.model.generator.state_dict().values(), student.model.ema.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_teacher_path_neither_folder_nor_hub_repo_is_a_clear_error(client, tmp_path):
    with pytest.raises(ValueError, match="neither a local folder nor a Hub repo id"):
        ContrastiveConsistencyPolicy(make_config(stage="distill", teacher_path=str(tmp_path / "no" / "such")))
    with pytest.raises(ValueError, match="no readable Hub model repo"):
        ContrastiveConsistencyPolicy(make_config(stage="distill", teacher_path="me/never_pushed"))
