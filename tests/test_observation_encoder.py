"""Image observations: LeRobot's DiffusionRgbEncoder, encoded once and shared; who owns the vision weights."""

import pytest
from draccus.utils import DecodingError
import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_contrastive.policy.modeling_contrastive_consistency import ContrastiveConsistencyPolicy
from tests.policy_helpers import ACTION_DIM, STATE_DIM, make_batch, make_config, make_policy

IMAGE = "observation.image"
STATE = "observation.state"
IMAGE_SHAPE = (3, 96, 96)
KEYPOINTS = 8  # spatial-softmax keypoints: 16 features per camera and step


def camera_inputs(cameras=(IMAGE,), state: bool = True) -> dict:
    inputs = {key: PolicyFeature(FeatureType.VISUAL, IMAGE_SHAPE) for key in cameras}
    if state:
        inputs[STATE] = PolicyFeature(FeatureType.STATE, (STATE_DIM,))
    return inputs


def image_policy(stage="teacher", cameras=(IMAGE,), state=True, **kwargs) -> ContrastiveConsistencyPolicy:
    kwargs = {"spatial_softmax_num_keypoints": KEYPOINTS, "crop_shape": (84, 84), "teacher_inference_steps": 1} | kwargs
    return make_policy(stage=stage, inputs=camera_inputs(cameras, state), **kwargs)


def image_batch(batch_size=2, cameras=(IMAGE,), state=True, n_obs=2, seed=0) -> dict[str, torch.Tensor]:
    batch = make_batch(batch_size, seed=seed, n_obs=n_obs)
    del batch["observation.environment_state"]
    if not state:
        del batch[STATE]
    g = torch.Generator().manual_seed(seed)
    for key in cameras:
        batch[key] = torch.randn(batch_size, n_obs, *IMAGE_SHAPE, generator=g)
    return batch


def count_calls(module: torch.nn.Module) -> list:
    calls = []
    module.register_forward_hook(lambda *_: calls.append(1))
    return calls


def test_state_only_conditioning_is_the_flattened_state_and_adds_no_weights():
    policy = make_policy(stage="teacher")
    batch = make_batch(4)
    expected = torch.cat([batch[STATE], batch["observation.environment_state"]], dim=-1).flatten(1)
    assert torch.equal(policy.model.observation(batch), expected)
    assert not any("observation_encoder" in key for key in policy.state_dict())


@pytest.mark.parametrize(
    ("cameras", "state", "separate", "dim"),
    [
        ((IMAGE,), True, False, 2 * (STATE_DIM + 2 * KEYPOINTS)),
        ((IMAGE,), False, False, 2 * 2 * KEYPOINTS),
        (("observation.images.top", "observation.images.side"), True, True, 2 * (STATE_DIM + 2 * 2 * KEYPOINTS)),
        (("observation.images.top", "observation.images.side"), False, False, 2 * 2 * 2 * KEYPOINTS),
    ],
    ids=["camera+state", "camera", "2 cameras separate+state", "2 cameras shared"],
)
def test_cameras_with_or_without_state_train_and_act(cameras, state, separate, dim):
    policy = image_policy(cameras=cameras, state=state, mode="binary", num_candidates=3,
                          use_separate_rgb_encoder_per_camera=separate)  # fmt: skip
    assert policy.model.observation_encoder.output_dim == dim
    assert len(policy.model.observation_encoder.rgb_encoders) == (len(cameras) if separate else 1)
    batch = image_batch(cameras=cameras, state=state)
    loss, _ = policy.forward(batch)
    loss.backward()
    grads = [p.grad for p in policy.model.observation_encoder.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    policy.eval()
    policy.reset()
    env_obs = {key: batch[key][:, -1] for key in policy.model.observation_encoder.keys}  # (B, ...) as from an env
    actions = [policy.select_action(env_obs) for _ in range(policy.config.n_action_steps + 1)]
    assert actions[0].shape == (2, ACTION_DIM) and torch.isfinite(torch.stack(actions)).all()


@pytest.mark.parametrize("stage", ["teacher", "distill"])
def test_each_observation_is_encoded_once_per_training_step_and_per_chunk(stage):
    policy = image_policy(stage=stage, mode="binary", num_candidates=4)
    online = count_calls(policy.model.observation_encoder.rgb_encoders[0])
    policy.forward(image_batch())  # generator, EMA target, teacher (distill) and critic share one encoding
    assert len(online) == 1
    policy.eval()
    inference_encoder = policy.model.observation_encoder if stage == "distill" else policy.model.ema_observation_encoder
    at_inference = count_calls(inference_encoder.rgb_encoders[0])
    sizes, scoring = [], []
    policy.model.ema.register_forward_hook(lambda module, args, out: sizes.append(args[0].shape[0]))
    if stage == "distill":  # a default student's candidates are scored by its teacher's f
        policy.model.teacher.register_forward_hook(lambda module, args, out: scoring.append(args[0].shape[0]))
    policy.predict_action_chunk(image_batch(batch_size=2))
    assert len(at_inference) == 1  # the 4 candidates and their scoring share one encoding
    # every sampling pass draws the 4 candidates of both observations at once (a teacher's Heun steps: several);
    # one more pass scores them with the generator's f (expert and amateur, every noise draw, batched)
    if stage == "teacher":
        sizes, scoring = sizes[:-1], sizes[-1:]
    draws = policy.config.decoding.score_draws
    assert draws == 2 and set(sizes) == {2 * 4} and scoring == [2 * 2 * 4 * draws]


def test_random_crop_in_training_centre_crop_in_eval():
    policy = image_policy()
    batch = image_batch()
    encoder = policy.model.observation_encoder
    torch.manual_seed(0)
    train_a, train_b = encoder(batch), encoder(batch)
    policy.eval()
    eval_a, eval_b = encoder(batch), encoder(batch)
    assert not torch.allclose(train_a, train_b)
    assert torch.equal(eval_a, eval_b)


def test_teacher_ema_tracks_the_online_encoder_and_is_frozen():
    policy = image_policy()
    with torch.no_grad():
        for p in policy.model.observation_encoder.parameters():
            p.add_(1.0)
    before = [p.clone() for p in policy.model.ema_observation_encoder.parameters()]
    policy.update()
    after = list(policy.model.ema_observation_encoder.parameters())
    assert all(not torch.equal(b, a) for b, a in zip(before, after, strict=True))
    assert not any(p.requires_grad for p in after)
    optimised = {id(p) for p in policy.get_optim_params()}
    assert all(id(p) in optimised for p in policy.model.observation_encoder.parameters())


def test_distill_takes_the_teachers_ema_encoder_frozen(tmp_path):
    teacher = image_policy(mode="binary", use_group_norm=False)  # BatchNorm: its statistics must not move
    with torch.no_grad():
        for p in teacher.model.observation_encoder.parameters():
            p.add_(0.01)
    teacher.update()
    teacher.save_pretrained(tmp_path)
    config = make_config(stage="distill", mode="binary", teacher_path=str(tmp_path), inputs=camera_inputs(),
                         spatial_softmax_num_keypoints=KEYPOINTS, use_group_norm=False)  # fmt: skip
    student = ContrastiveConsistencyPolicy(config)
    expected = teacher.model.ema_observation_encoder.state_dict()
    assert all(torch.equal(v, expected[k]) for k, v in student.model.observation_encoder.state_dict().items())
    assert not hasattr(student.model, "ema_observation_encoder")
    assert not any(p.requires_grad for p in student.model.observation_encoder.parameters())
    student.train()
    loss, _ = student.forward(image_batch())
    loss.backward()
    state = student.model.observation_encoder.state_dict()
    assert all(torch.equal(v, expected[k]) for k, v in state.items())  # BatchNorm running stats included


def test_image_policy_save_load_gives_the_same_actions(tmp_path):
    policy = image_policy(stage="distill", mode="binary", num_candidates=2)
    policy.save_pretrained(tmp_path)
    loaded = ContrastiveConsistencyPolicy.from_pretrained(tmp_path)
    batch = image_batch()
    actions = []
    for p in (policy, loaded):
        p.eval()
        torch.manual_seed(3)
        actions.append(p.predict_action_chunk(batch))
    assert torch.equal(*actions)


def test_teacher_with_other_cameras_is_refused(tmp_path):
    image_policy(mode="binary").save_pretrained(tmp_path)
    config = make_config(stage="distill", mode="binary", teacher_path=str(tmp_path), inputs=camera_inputs(state=False),
                         spatial_softmax_num_keypoints=KEYPOINTS)  # fmt: skip
    with pytest.raises(ValueError, match="feature observation.state: teacher \\(2,\\) vs student None"):
        ContrastiveConsistencyPolicy(config)


def test_bad_vision_settings_name_the_flag():
    with pytest.raises(ValueError, match="crop_shape=\\(100, 100\\)"):
        image_policy(crop_shape=(100, 100))
    with pytest.raises(DecodingError, match="use_group_norm=True is not allowed; allowed: false"):
        make_config(pretrained_backbone_weights="ResNet18_Weights.IMAGENET1K_V1")
    inputs = camera_inputs(("observation.images.a",))
    inputs["observation.images.b"] = PolicyFeature(FeatureType.VISUAL, (3, 64, 64))
    with pytest.raises(ValueError, match="same \\(C, H, W\\)"):
        make_policy(inputs=inputs)
