"""The policy contract: shapes, learning, save/load, stages, and errors before any training step."""

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy
from lerobot_contrastive.policy.processor_contrastive_consistency import make_annotation_step
from tests.policy_helpers import features, make_batch, make_config, make_policy


def _observation(batch_size: int = 3) -> dict[str, torch.Tensor]:
    batch = make_batch(batch_size)
    return {k: batch[k][:, -1] for k in ("observation.state", "observation.environment_state")}


@pytest.mark.parametrize(("stage", "steps"), [("distill", 1), ("distill", 3), ("teacher", 2)])
def test_chunk_shape_and_range(stage, steps):
    policy = make_policy(stage=stage, inference_steps=steps, teacher_inference_steps=steps)
    policy.eval()
    chunk = policy.predict_action_chunk(make_batch(3))
    assert chunk.shape == (3, policy.config.n_action_steps, 2)
    assert bool(torch.isfinite(chunk).all()) and chunk.abs().max() <= 1.0


def test_select_action_replans_every_n_action_steps():
    policy = make_policy(stage="distill")
    policy.eval()
    calls = []
    policy.model.ema.register_forward_hook(lambda *_: calls.append(1))
    actions = [policy.select_action(_observation()) for _ in range(2 * policy.config.n_action_steps)]
    assert all(a.shape == (3, 2) for a in actions)
    assert len(calls) == 2  # one generator pass per chunk of n_action_steps actions
    policy.reset()
    policy.select_action(_observation())
    assert len(calls) == 3


def test_teacher_training_reduces_denoising_error_on_a_fixed_batch():
    policy = make_policy(stage="teacher")
    batch = make_batch(16)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=3e-3)

    def fixed_error() -> float:
        generator = torch.Generator().manual_seed(123)
        x0 = batch["action"]
        sigma = torch.full((16,), 0.5)
        noisy = x0 + sigma.reshape(-1, 1, 1) * torch.randn(x0.shape, generator=generator)
        with torch.no_grad():
            denoised = policy.model.generator(noisy, sigma, sigma, policy.model.observation(batch), torch.zeros(16, 2))
        return (denoised - x0).pow(2).mean().item()

    before = fixed_error()
    for _ in range(60):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert fixed_error() < 0.5 * before


def test_ema_follows_the_generator_after_update():
    policy = make_policy(stage="teacher")
    with torch.no_grad():
        for p in policy.model.generator.parameters():
            p.add_(1.0)
    before = [p.clone() for p in policy.model.ema.parameters()]
    policy.update()
    moved = [not torch.equal(b, p) for b, p in zip(before, policy.model.ema.parameters(), strict=False)]
    assert all(moved) and policy.model.ema_updates.item() == 1
    assert not any(p.requires_grad for p in policy.model.ema.parameters())
    assert all(p.requires_grad for p in policy.get_optim_params())


@pytest.mark.parametrize("stage", ["teacher", "distill"])
def test_save_pretrained_round_trip_gives_the_same_actions(tmp_path, stage):
    policy = make_policy(stage=stage, mode="binary", num_candidates=4)
    policy.save_pretrained(tmp_path)
    loaded = ContrastiveConsistencyPolicy.from_pretrained(tmp_path)
    assert_same_chunks(policy, loaded)
    assert loaded.config.decoding.num_candidates == 4 and loaded.config.contrastive.mode == "binary"


def test_distill_loads_teacher_and_warm_starts_the_student(tmp_path):
    teacher = make_policy(stage="teacher", mode="binary", contrastive={"contrast": "both"})
    for _ in range(3):
        teacher.update()
    teacher.save_pretrained(tmp_path)
    # down_dims as a list (a user's Python call, a JSON config) matches the teacher's saved tuple.
    config = make_config(
        stage="distill", mode="binary", teacher_path=str(tmp_path), contrastive={"contrast": "both"},
        down_dims=[16, 32],
    )  # fmt: skip
    student = ContrastiveConsistencyPolicy(config)
    for name in ("teacher", "generator", "ema"):
        for a, b in zip(getattr(student.model, name).state_dict().values(), teacher.model.ema.state_dict().values(), strict=True):
            assert torch.equal(a, b)
    for a, b in zip(student.model.critic.state_dict().values(), teacher.model.critic.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    # The EMA continues from the teacher's update count (its decay does not restart at 0.1).
    assert student.model.ema_updates.item() == 3
    assert student.model.reference is None  # a student's reference is its teacher


@pytest.mark.parametrize(
    ("teacher_contrastive", "student_contrastive", "reason"),
    [
        ({"mode": "off"}, {"mode": "binary"}, "quality conditioning: teacher off"),
        ({"mode": "binary"}, {"mode": "off"}, "quality conditioning: teacher on"),
        (
            {"mode": "binary"},
            {"mode": "continuous"},
            "teacher conditioned on quality.label vs student on quality.score",
        ),
        # A forgotten (or different) guidance flag would silently distil an unguided (or differently guided) student.
        ({"mode": "binary", "guidance_weight": 2.0}, {"mode": "binary"},
         r"guidance: teacher contrastive.guidance_weight=2.0 vs student 0.0; distil with "
         r"--policy.contrastive.guidance_weight=2.0"),
        ({"mode": "binary"}, {"mode": "binary", "guidance_weight": 1.0}, "guidance_weight=0.0 vs student 1.0"),
        ({"mode": "binary", "guidance_weight": 1.0, "contrast": "none", "ambient_sigma_min": 1.0,
          "ambient_guidance": True},
         {"mode": "binary", "guidance_weight": 1.0, "contrast": "none"},
         r"ambient guidance: teacher contrastive.ambient_guidance=True \(ambient_sigma_min=1.0\) vs student False"),
    ],
)
def test_distill_refuses_a_teacher_with_other_quality_conditioning(
    tmp_path, teacher_contrastive, student_contrastive, reason
):
    teacher = make_policy(stage="teacher", mode=teacher_contrastive.pop("mode"), contrastive=teacher_contrastive)
    teacher.save_pretrained(tmp_path)
    config = make_config(stage="distill", mode=student_contrastive.pop("mode"), teacher_path=str(tmp_path),
                         contrastive=student_contrastive)  # fmt: skip
    with pytest.raises(ValueError, match=reason):
        ContrastiveConsistencyPolicy(config)


def test_distill_without_a_loadable_teacher_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="teacher_path"):
        ContrastiveConsistencyPolicy(make_config(stage="distill"))
    with pytest.raises(ValueError, match="No loadable teacher"):
        ContrastiveConsistencyPolicy(make_config(stage="distill", teacher_path=str(tmp_path / "missing")))


def test_mismatched_teacher_is_a_clear_error(tmp_path):
    make_policy(stage="teacher", down_dims=(16, 16)).save_pretrained(tmp_path)
    with pytest.raises(ValueError, match="down_dims"):
        ContrastiveConsistencyPolicy(make_config(stage="distill", teacher_path=str(tmp_path)))


def test_loading_a_policy_and_reading_a_teacher_leave_the_temp_folder_as_they_found_it(tmp_path, monkeypatch):
    """LeRobot's `PreTrainedConfig.from_pretrained` leaves its merged config in the temp folder (docs/upstream.md);
    the plugin's own loads (`from_pretrained`, the distill teacher's config) leave nothing."""
    import tempfile

    from lerobot.configs import PreTrainedConfig

    make_policy(stage="teacher", mode="binary").save_pretrained(tmp_path / "teacher")
    temp = tmp_path / "tmp"  # the temp folder of this test, which no other process writes to
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    PreTrainedConfig.from_pretrained(tmp_path / "teacher")
    (leftover,) = temp.iterdir()  # LeRobot's own load: one file left behind
    assert leftover.suffix == ".json"
    loaded = ContrastiveConsistencyPolicy.from_pretrained(tmp_path / "teacher")
    config = make_config(stage="distill", mode="binary", teacher_path=str(tmp_path / "teacher"))
    student = ContrastiveConsistencyPolicy(config)
    assert loaded.config.stage == "teacher" and student.model.teacher is not None
    assert list(temp.iterdir()) == [leftover] and tempfile.tempdir == str(temp)


def test_a_distill_checkpoint_is_not_a_teacher(tmp_path):
    make_policy(stage="distill").save_pretrained(tmp_path)
    with pytest.raises(ValueError, match="not a contrastive_consistency teacher-stage"):
        ContrastiveConsistencyPolicy(make_config(stage="distill", teacher_path=str(tmp_path)))


@pytest.mark.parametrize(
    "missing", [("action",), ("observation.state", "observation.environment_state")], ids=["action", "observations"]
)
def test_missing_features_are_named(missing):
    inputs, outputs = features()
    for key in missing:
        inputs.pop(key, None)
        outputs.pop(key, None)
    config = ContrastiveConsistencyConfig(input_features=inputs, output_features=outputs, device="cpu")
    with pytest.raises(ValueError, match=r"`action` and at least one of `observation.state`.*camera"):
        ContrastiveConsistencyPolicy(config)


def test_wrong_feature_shape_is_an_error():
    inputs, outputs = features()
    inputs["observation.environment_state"] = PolicyFeature(FeatureType.ENV, (8, 2))
    config = ContrastiveConsistencyConfig(input_features=inputs, output_features=outputs, device="cpu")
    with pytest.raises(ValueError, match="flat vector"):
        ContrastiveConsistencyPolicy(config)


def test_contrastive_mode_without_labels_in_batch_names_the_annotator():
    policy = make_policy(mode="binary")
    batch = make_batch(4)
    del batch["quality.label"]
    with pytest.raises(ValueError, match="lerobot-contrastive-annotate"):
        policy.forward(batch)


def test_contrastive_mode_on_an_unannotated_dataset_fails_before_training(tmp_path):
    class Meta:  # what make_policy records on the config: only `root` is read
        root = tmp_path

    config = make_config(mode="continuous")
    config._runtime_dataset_meta = Meta()
    with pytest.raises(ValueError, match="lerobot-contrastive-annotate"):
        make_annotation_step(config)
    config = make_config(mode="off")
    config._runtime_dataset_meta = Meta()
    assert not make_annotation_step(config).has_labels()  # off needs no labels


def test_segment_labels_with_every_demo_mostly_good_still_have_both_classes(tmp_path):
    """Segment labels: demo 0 goes bad in its last frame, so the dataset has bad frames to contrast although every
    demo's mean label is >= 0.5; without that frame every frame is good, and training stops."""
    import pandas as pd

    from lerobot_contrastive.annotation.label_checks import check_both_classes

    (tmp_path / "data" / "chunk-000").mkdir(parents=True)
    path = tmp_path / "data" / "chunk-000" / "file-000.parquet"
    frames = pd.DataFrame({"index": range(8), "episode_index": [0, 0, 0, 0, 1, 1, 2, 2],
                           "quality.label": [1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0]})  # fmt: skip
    frames.to_parquet(path)
    check_both_classes(tmp_path, "quality.label", "binary")
    frames.assign(**{"quality.label": 1.0}).to_parquet(path)
    with pytest.raises(ValueError, match=r"all 3 demonstrations .* are good \(3 good, 0 bad"):
        check_both_classes(tmp_path, "quality.label", "binary")


def test_one_class_of_labels_stops_training_with_the_counts_and_the_loss_stays_defined(tmp_path):
    """All demos good: an error before training that counts them by the quality the mode reads (a batch of one class
    still has a finite loss)."""
    import pandas as pd

    (tmp_path / "data" / "chunk-000").mkdir(parents=True)
    frames = pd.DataFrame({"index": range(6), "episode_index": [0, 0, 1, 1, 2, 2], "quality.label": [1.0] * 6,
                           "quality.score": [0.0, 0.0, 0.2, 0.2, 1.0, 1.0], "quality.strength": [1.0] * 6})  # fmt: skip
    frames.to_parquet(tmp_path / "data" / "chunk-000" / "file-000.parquet")

    class Meta:
        root = tmp_path

    config = make_config(mode="binary")
    config._runtime_dataset_meta = Meta()
    with pytest.raises(ValueError, match=r"all 3 demonstrations .* are good \(3 good, 0 bad by `quality.label`"):
        make_annotation_step(config)
    config = make_config(mode="continuous")  # reads quality.score: 2 bad, 1 good
    config._runtime_dataset_meta = Meta()
    assert make_annotation_step(config).has_labels()
    batch = make_batch(4)
    batch["quality.label"] = torch.ones(4)
    loss, _ = make_policy(mode="binary").forward(batch)
    assert torch.isfinite(loss)


def test_mode_off_from_the_command_line_is_not_a_yaml_boolean():
    import draccus

    from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConfig

    assert draccus.parse(ContrastiveConfig, args=["--mode=off"]).mode == "off"
    assert draccus.parse(ContrastiveConfig, args=["--mode=binary"]).mode == "binary"


@pytest.mark.parametrize(
    ("contrastive", "teacher_kept"),
    [
        ({"reference": "amateur"}, True),  # the student does not train the contrast: the teacher's f scores
        ({"reference": "amateur", "distill_generator_weight": 0.1}, False),  # the student's own f scores
        ({"reference": "frozen"}, True),  # the student's f is measured against the teacher
    ],
)
def test_an_inference_export_keeps_the_teacher_only_when_decoding_reads_it(tmp_path, contrastive, teacher_kept):
    from safetensors import safe_open

    from lerobot_contrastive.policy import checkpointing

    policy = make_policy(stage="distill", mode="binary", num_candidates=4, contrastive=contrastive)
    for module in (policy.model.ema, policy.model.teacher):  # distinct weights, so a missing teacher would change the picks
        for p in module.parameters():
            p.data.normal_()
    with checkpointing.inference_export():
        policy.save_pretrained(tmp_path)
    with safe_open(str(tmp_path / "model.safetensors"), framework="pt") as f:
        keys = list(f.keys())
    assert not any(k.startswith("model.generator.") for k in keys)
    assert any(k.startswith("model.teacher.") for k in keys) == teacher_kept
    assert_same_chunks(policy, ContrastiveConsistencyPolicy.from_pretrained(tmp_path))


def assert_same_chunks(policy: ContrastiveConsistencyPolicy, loaded: ContrastiveConsistencyPolicy) -> None:
    """Both policies give the same action chunks under the same seed (eval mode)."""
    for p in (policy, loaded):
        p.eval()
    batch = make_batch(2)
    torch.manual_seed(5)
    expected = policy.predict_action_chunk(batch)
    torch.manual_seed(5)
    assert torch.equal(loaded.predict_action_chunk(batch), expected)


def test_private_tempdirs_of_several_threads_do_not_remove_each_others_files():
    """The grid runner loads policies in several threads of one process: each load's temp file must survive it."""
    import tempfile
    import threading
    import time

    from lerobot_contrastive.policy import checkpointing

    errors = []

    def load():
        try:
            with checkpointing.private_tempdir():
                with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
                    f.write("{}")
                time.sleep(0.2)  # another thread's block would start (and end) meanwhile without the lock
                assert open(f.name).read() == "{}"
        except Exception as err:  # noqa: BLE001 - collected for the assertion below
            errors.append(err)

    threads = [threading.Thread(target=load) for _ in range(4)]
    for t in threads:
        t.start()
        time.sleep(0.05)
    for t in threads:
        t.join()
    assert not errors, errors
