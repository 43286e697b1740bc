"""The contrast and the distillation when good demonstrations are a minority: a bad sample's push with batch
negatives moves its own chunk alone, every distillation sample trains the student's maps that are read, the nearest
bad state weighs agent and block alike and is never in the frame's own episode, and continuous mode splits good from
bad by one quality everywhere."""

import logging
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import NormalizerProcessorStep
from lerobot.processor.converters import create_transition

from lerobot_contrastive.annotation.labels import GOOD_THRESHOLD
from lerobot_contrastive.policy.contrast import guided_denoiser, reward_logs
from lerobot_contrastive.policy.losses import dsm_loss, noised, quality_contrastive_loss
from lerobot_contrastive.policy.negatives import NEGATIVES_KEY, NearestBadChunksStep
from tests.policy_helpers import ENV_DIM, STATE_DIM, make_batch, make_config, make_policy


# ------------------------------------------------------------------------------------------------ batch negatives
def test_a_bad_rows_push_over_batch_negatives_moves_its_own_chunk_alone():
    """Gradient descent on eq. 3.5: a bad row lowers f(s_i, a_i) and leaves f(s_i, a_j) of other states' chunks;
    a good row (and a continuous one's pull) lowers them. The loss value is eq. 3.5's."""
    logits = torch.tensor([[0.5, 1.0, -0.2], [0.3, -1.0, 2.0], [1.5, 0.1, 0.0]], requires_grad=True)
    quality, positive = torch.tensor([1.0, 0.0, 0.3]), torch.zeros(3, dtype=torch.long)
    loss = quality_contrastive_loss(logits, quality, positive)
    (grad,) = torch.autograd.grad(loss.sum(), logits)
    assert bool((grad[1, 1:] == 0).all()) and grad[1, 0] > 0  # bad: its own chunk pushed down, alone
    assert grad[0, 0] < 0 and bool((grad[0, 1:] > 0).all())  # good: own pulled up, the others pushed down
    assert bool((grad[2, 1:] > 0).all())  # q = 0.3: only the pull (weight 0.3) moves the other chunks, down
    eq_3_5 = -(quality * logits.log_softmax(1)[:, 0] + (1 - quality) * (-logits).log_softmax(1)[:, 0])
    assert torch.allclose(loss, eq_3_5)


def test_the_generators_batch_contrast_never_raises_f_on_other_states_chunks_under_bad_samples():
    policy = make_policy(mode="binary", contrastive={"generator_negatives": 3})
    batch = make_batch(6)
    obs = policy.model.observation(batch)
    loss, _, reward = policy.model.generator_contrast_loss(obs, batch["action"], torch.zeros(6))
    (grad,) = torch.autograd.grad(loss.sum(), reward)  # reward (B, M): own chunk at column 0
    assert bool((grad[:, 1:] == 0).all()) and bool((grad[:, 0] > 0).all())


# ------------------------------------------------------------------------------------------ guidance, distillation
def _conditions(network: torch.nn.Module) -> list[torch.Tensor]:
    calls = []
    network.register_forward_hook(lambda m, args, out: calls.append(args[4].clone()))
    return calls


def _distill_terms(policy, batch, seed: int = 3) -> dict[str, torch.Tensor]:
    torch.manual_seed(seed)
    return policy.model.imitation_terms(policy.model.observation(batch), batch["action"], batch["quality.label"])


def test_the_students_good_map_is_distilled_on_every_sample_without_guidance():
    """w = 0: the CTM target (EMA) and the teacher ODE are both "good" for bad-labelled samples too."""
    policy = make_policy(stage="distill", mode="binary")
    target, teacher = _conditions(policy.model.ema), _conditions(policy.model.teacher)
    _distill_terms(policy, make_batch(8))  # half bad-labelled
    n = 8 * policy.config.noise_samples_per_item
    assert len(target) == 3 and all(c.shape == (n, 2) and bool((c == 1).all()) for c in target)
    assert teacher and all(bool((c == 1).all()) for c in teacher)


def test_a_guided_students_denoising_term_regresses_onto_the_guided_teacher_at_every_sample():
    """w > 0: g(x_sigma, sigma, sigma | good) against D(x | good) + w (D(x | good) - D(x | bad)) of the teacher,
    draw for draw, for bad-labelled samples too (the guided ODE has no data of its own)."""
    weight = 2.0
    policy = make_policy(stage="distill", mode="binary", contrastive={"guidance_weight": weight})
    model = policy.model
    model.teacher.load_state_dict({k: v + 0.05 * torch.randn_like(v) for k, v in model.ema.state_dict().items()})
    policy.eval()  # no label dropout draw
    batch, k = make_batch(4), policy.config.noise_samples_per_item
    terms = _distill_terms(policy, batch)
    obs_k, x0_k = model.observation(batch).repeat_interleave(k, 0), batch["action"].repeat_interleave(k, 0)
    torch.manual_seed(3)
    sigma = model.schedule.sample_training_sigmas(4 * k, policy.config.p_mean, policy.config.p_std)
    x_sigma = noised(x0_k, sigma)
    with torch.no_grad():
        target = guided_denoiser(policy.config, model.teacher, obs_k, weight)(x_sigma, sigma)
        good = torch.ones(4 * k, 2)
        dsm = dsm_loss(
            model.generator(x_sigma, sigma, sigma, obs_k, good), target, sigma, model.huber_c, model.schedule
        )
    assert torch.allclose(terms["dsm_loss"], dsm.reshape(4, k).mean(1), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("weight", [0.0, 1.0])
def test_a_student_scored_against_its_own_amateur_distils_that_map_on_every_sample_too(weight):
    """With its own contrast against the "bad" branch (distill_generator_weight > 0), the student's bad map is read
    as the reference: it is distilled from the teacher's (unguided) bad ODE on every sample, beside the good map."""
    policy = make_policy(stage="distill", mode="binary",
                         contrastive={"guidance_weight": weight, "distill_generator_weight": 0.1})  # fmt: skip
    target = _conditions(policy.model.ema)
    _distill_terms(policy, make_batch(8))
    n = 8 * policy.config.noise_samples_per_item
    good = [c for c in target if bool((c == 1).all())]
    bad = [c for c in target if bool((c[:, 0] == 0).all() and (c[:, 1] == 1).all())]
    assert len(good) == len(bad) == 3 and all(c.shape[0] == n for c in good + bad)


# ---------------------------------------------------------------------------------------------- neighbour negatives
def _write_dataset(root: Path, frames: list[dict]) -> Path:
    """A data parquet of `frames` (episode, label, score, state (2,), env (16,)), frame `index` in order."""
    n = len(frames)
    column = {
        "index": pa.array(np.arange(n, dtype=np.int64)),
        "episode_index": pa.array(np.array([f["episode"] for f in frames], dtype=np.int64)),
        "quality.label": pa.array(np.array([f["label"] for f in frames], dtype=np.float32)),
        "quality.score": pa.array(np.array([f["score"] for f in frames], dtype=np.float32)),
    }
    for key, width, values in (("action", 2, [np.full(2, i / n) for i in range(n)]),
                               ("observation.state", STATE_DIM, [f["state"] for f in frames]),
                               ("observation.environment_state", ENV_DIM, [f["env"] for f in frames])):  # fmt: skip
        column[key] = pa.array([np.asarray(v, np.float32).tolist() for v in values], type=pa.list_(pa.float32(), width))
    (root / "data" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(column), root / "data" / "chunk-000" / "file-000.parquet")
    return root


def _frame(episode, label, state=(0.0, 0.0), env=0.0, score=None) -> dict:
    score = label if score is None else score
    return {"episode": episode, "label": label, "score": score, "state": state, "env": np.full(ENV_DIM, env)}


def _index(root: Path, mode: str = "binary", negatives: int = 1) -> NearestBadChunksStep:
    config = make_config(mode=mode, contrastive={"negatives": "neighbours", "generator_negatives": negatives})
    identity = NormalizerProcessorStep(features={}, norm_map={}, stats=None)
    return NearestBadChunksStep.from_dataset(root, config, identity)


def test_the_nearest_bad_state_weighs_the_agent_and_the_block_alike(tmp_path):
    """Each input group counts as the mean of its squared differences: an agent 0.5 away in both of its 2 dims is
    farther than a block 0.3 away in its 16 (the plain distance, 0.71 against 1.2, had the block 8 times heavier)."""
    frames = [_frame(0, 1.0), _frame(1, 0.0, state=(0.5, 0.5)), _frame(2, 0.0, env=0.3), _frame(3, 0.0, env=5.0)]
    nearest = _index(_write_dataset(tmp_path, frames)).table["nearest"]
    assert nearest[0].tolist() == [2]


def test_a_bad_frames_negatives_are_never_of_its_own_episode(tmp_path):
    """Two long bad episodes far apart: a bad frame's nearest bad frames are all of its own episode, yet its
    negatives come from the other one (the nearest of it), never from its own, never itself."""
    frames = [_frame(0, 1.0, state=(0.5, 0.5))]
    frames += [_frame(1, 0.0, state=(0.001 * i, 0.0)) for i in range(80)]
    frames += [_frame(2, 0.0, state=(1.0 + 0.001 * i, 1.0)) for i in range(80)]
    step = _index(_write_dataset(tmp_path, frames), negatives=2)
    episode = np.array([f["episode"] for f in frames])
    nearest = step.table["nearest"].numpy()
    assert bool((episode[nearest] != episode[:, None]).all())
    assert set(nearest[1:81].reshape(-1)) == {81, 82} and set(nearest[81:].reshape(-1)) == {79, 80}  # the nearest ends


def test_the_frames_of_the_only_bad_episode_get_noised_own_chunks_and_the_build_says_so(tmp_path, caplog):
    frames = [_frame(0, 1.0)] + [_frame(1, 0.0, state=(0.01 * i, 0.0)) for i in range(5)] + [_frame(2, 1.0)]
    with caplog.at_level(logging.WARNING):
        step = _index(_write_dataset(tmp_path, frames), negatives=2)
    assert "all 5 bad frames are in episode 1, so its 5 frames have no bad frame of another episode" in caplog.text
    nearest = step.table["nearest"]
    assert bool((nearest[1:6] == -1).all()) and set(nearest[[0, 6]].reshape(-1).tolist()) <= {1, 2, 3, 4, 5}
    own = torch.full((3, 16, 2), 0.3)
    out = step(create_transition(action=own, complementary_data={"index": torch.tensor([0, 2, 6])}))
    negatives = out[TransitionKey.COMPLEMENTARY_DATA][NEGATIVES_KEY]
    assert negatives.shape == (3, 2, 16, 2)
    table_actions = set(step.table["actions"][1:6].reshape(-1).tolist())  # the bad episode's actions
    assert set(negatives[[0, 2]].reshape(-1).tolist()) <= table_actions  # good frames: the bad episode's chunks
    noise = negatives[1] - own[1]  # the bad frame: its own chunk, noised
    assert 0 < noise.abs().mean() < 0.2 and not set(negatives[1].reshape(-1).tolist()) & table_actions


# ----------------------------------------------------------------------------------------------- continuous mode
def test_continuous_mode_takes_its_negatives_from_the_frames_its_logs_call_bad(tmp_path):
    """Continuous mode reads the score: the frames whose score is below GOOD_THRESHOLD are bad for the negatives
    and for the logs alike, whatever `quality.label` says (label and score disagree on episodes 1 and 2 here)."""
    frames = [_frame(0, 1.0, score=1.0), _frame(1, 0.0, score=0.8, env=0.1), _frame(2, 1.0, score=0.2, env=0.2),
              _frame(3, 0.0, score=0.0, env=0.3)]  # fmt: skip
    root = _write_dataset(tmp_path, frames)
    batch = {key: torch.tensor([f[name] for f in frames]) for key, name in (("quality.label", "label"),
                                                                           ("quality.score", "score"))}  # fmt: skip
    own = torch.stack([torch.arange(4.0), torch.zeros(4)], dim=1)  # f of the own chunk = the frame's row
    for mode in ("continuous", "binary"):
        negatives = sorted(set(_index(root, mode).table["nearest"].reshape(-1).tolist()))
        quality = batch[make_config(mode=mode).quality_feature]  # what the policy reads in this mode
        assert negatives == torch.nonzero(quality < GOOD_THRESHOLD).reshape(-1).tolist(), mode
        assert reward_logs(own, torch.ones(4), quality)["reward_bad"] == pytest.approx(np.mean(negatives)), mode
