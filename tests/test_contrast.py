"""The contrast module: same-state negatives, references in distribution, the contrast's sigma range, logs that mean
the same for good and bad samples, label dropout, the ambient baseline and guidance by the "bad" condition."""

import numpy as np
import pytest
import torch
from lerobot.processor import NormalizerProcessorStep, PolicyProcessorPipeline
from lerobot.processor.converters import create_transition
from lerobot.lerobot_types import TransitionKey

from lerobot_contrastive.data.parquet_columns import read_columns
from lerobot_contrastive.flags import InvalidFlag
from lerobot_contrastive.policy.contrast import (
    Head,
    ambient_condition,
    ambient_sigmas,
    ambient_weight,
    guided_denoiser,
    ordering_accuracy,
    reward_logs,
    training_condition,
)
from lerobot_contrastive.policy.losses import (
    ctm_loss,
    dsm_loss,
    noised,
    quality_contrastive_loss,
    same_state_contrastive_loss,
)
from lerobot_contrastive.policy.negatives import NEGATIVES_KEY, NearestBadChunksStep, noised_chunks
from tests.conftest import annotated_simulation
from tests.policy_helpers import make_batch, make_config, make_policy


# ----------------------------------------------------------------------------------------- same-state negatives
@pytest.mark.parametrize("kind", ["ou", "bias"])
def test_noised_negatives_are_the_own_chunk_plus_temporally_correlated_noise(kind):
    torch.manual_seed(0)
    chunks = torch.zeros(64, 16, 2)
    noised = noised_chunks(chunks, 3, kind, std=0.1)
    assert noised.shape == (64, 3, 16, 2)
    noise = noised.flatten(0, 1)  # (192, 16, 2): own chunk 0
    assert 0.05 < noise.std().item() < 0.15  # stationary from the first step (burn-in / random phase)
    lag1 = torch.corrcoef(torch.stack([noise[:, :-1].flatten(), noise[:, 1:].flatten()]))[0, 1]
    assert lag1 > 0.7  # temporally correlated, the paper's noise, not white noise
    torch.manual_seed(0)
    assert torch.equal(noised_chunks(chunks, 3, kind, std=0.1), noised)  # seeded by torch


def test_same_state_loss_never_pulls_a_negative_up():
    """Gradient descent on the loss: a negative's f never rises; a bad sample's loss moves its own chunk alone."""
    logits = torch.tensor([[0.5, 1.0, -0.2], [0.3, -1.0, 2.0], [1.5, 0.1, 0.0]], requires_grad=True)
    quality = torch.tensor([1.0, 0.0, 0.6])
    (grad,) = torch.autograd.grad(same_state_contrastive_loss(logits, quality).sum(), logits)
    assert bool((grad[:, 1:] >= 0).all())  # descent lowers (or keeps) every negative
    assert bool((grad[1, 1:] == 0).all()) and grad[1, 0] > 0  # bad: the own chunk pushed down, alone
    assert grad[0, 0] < 0  # good: the own chunk pulled up
    # The batch form's push, too, leaves the other candidates alone under a bad sample's observation.
    (batch_grad,) = torch.autograd.grad(quality_contrastive_loss(logits, quality, torch.zeros(3).long()).sum(), logits)
    assert bool((batch_grad[1, 1:] == 0).all()) and batch_grad[1, 0] > 0


def test_noised_negatives_reach_the_generators_loss():
    policy = make_policy(mode="binary", contrastive={"negatives": "noised", "generator_negatives": 2})
    batch = make_batch(6)
    chunks = policy.model.contrast.candidates(batch["action"], None)
    assert chunks.shape == (6, 3, 16, 2) and torch.equal(chunks[:, 0], batch["action"])
    assert 0 < (chunks[:, 1:] - chunks[:, :1]).abs().mean() < 0.2  # close to the own chunk, not another state's
    loss, logs = policy.forward(batch)
    assert torch.isfinite(loss) and {"generator_contrast_loss", "reward_gap_bad"} <= set(logs)


def test_nearest_bad_chunks_are_other_episodes_bad_frames_at_the_nearest_state(tmp_path):
    root = annotated_simulation(tmp_path, 6, 48)
    config = make_config(mode="binary", contrastive={"negatives": "neighbours", "generator_negatives": 2})
    identity = NormalizerProcessorStep(features={}, norm_map={}, stats=None)
    step = NearestBadChunksStep.from_dataset(root, config, identity)
    cols = read_columns(root, ["index", "episode_index", "quality.label", "action", "observation.state",
                               "observation.environment_state"])  # fmt: skip
    label, episode = cols["quality.label"].reshape(-1), cols["episode_index"].reshape(-1)
    assert 0 < (label < 0.5).sum() < len(label)
    # each group scaled by 1 / sqrt(its dims): agent and block weigh the same
    state = np.concatenate([cols["observation.state"] / 2**0.5, cols["observation.environment_state"] / 4], axis=1)
    good = np.flatnonzero(label >= 0.5)[:5]
    index = torch.as_tensor(cols["index"][good])
    out = step(create_transition(action=torch.zeros(5, 16, 2), complementary_data={"index": index}))
    negatives = out[TransitionKey.COMPLEMENTARY_DATA][NEGATIVES_KEY]
    assert negatives.shape == (5, 2, 16, 2)
    for row, frame in enumerate(good):
        nearest = step.table["nearest"][frame].numpy()
        assert bool((label[nearest] < 0.5).all()) and bool((episode[nearest] != episode[frame]).all())
        bad = np.flatnonzero((label < 0.5) & (episode != episode[frame]))
        distance = np.linalg.norm(state[bad] - state[frame], axis=1)
        assert np.linalg.norm(state[nearest[0]] - state[frame]) == pytest.approx(distance.min())
        # the chunk of frame j starts n_obs_steps - 1 frames before it, clamped to its episode
        rows = np.clip(nearest[0] - 1 + np.arange(16), *np.flatnonzero(episode == episode[nearest[0]])[[0, -1]])
        assert np.allclose(negatives[row, 0].numpy(), cols["action"][rows])
    # inference (no frame index) passes through
    assert NEGATIVES_KEY not in (
        step(create_transition(action=torch.zeros(1, 2)))[TransitionKey.COMPLEMENTARY_DATA] or {}
    )
    # saved with the preprocessor and found again by name (as --resume and lerobot-eval load it)
    pipeline = PolicyProcessorPipeline(steps=[step], name="negatives")
    pipeline.save_pretrained(tmp_path / "pre")
    (loaded,) = PolicyProcessorPipeline.from_pretrained(tmp_path / "pre", "negatives.json").steps
    assert all(torch.equal(loaded.table[k], v) for k, v in step.table.items()) and loaded.horizon == 16


def test_neighbour_negatives_without_the_processor_step_name_it():
    policy = make_policy(mode="binary", contrastive={"negatives": "neighbours", "reference_warmup_steps": 1})
    with pytest.raises(ValueError, match="nearest_bad_chunks"):
        policy.forward(make_batch(4))
    batch = make_batch(4) | {NEGATIVES_KEY: torch.rand(4, 1, 16, 2)}
    assert torch.isfinite(policy.forward(batch)[0])


# ------------------------------------------------------------------------------------------------- references
def _df_de(policy, batch) -> torch.Tensor:
    """|df / d e| of the own chunks' implicit reward at the contrast's current state, (B,)."""
    torch.manual_seed(2)
    obs = policy.model.observation(batch)
    with torch.no_grad():
        reward = policy.model.generator_contrast_loss(obs, batch["action"], None)[2][:, 0]
    c = policy.config.contrastive
    return c.beta * (1 - (reward / c.reward_bound) ** 2)


def test_the_frozen_reference_is_a_trained_snapshot_so_f_is_not_saturated_when_the_contrast_starts():
    """infonce (no quality condition): the reference is the generator after the warm-up, not the random init."""
    warmup = 30
    policy = make_policy(mode="infonce", contrastive={"reference_warmup_steps": warmup})
    assert policy.config.contrastive.reference == "frozen"
    batch = make_batch(8)
    optimizer = torch.optim.Adam(policy.get_optim_params(), lr=3e-3)
    for _ in range(warmup):
        loss, logs = policy.forward(batch)
        assert "generator_contrast_loss" not in logs  # denoising alone during the warm-up
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        policy.update()
    for snapshot, trained in zip(policy.model.reference.parameters(), policy.model.generator.parameters(), strict=True):
        assert torch.equal(snapshot, trained)
    assert "generator_contrast_loss" in policy.forward(batch)[1]
    assert bool((_df_de(policy, batch) > 0.9 * policy.config.contrastive.beta).all())  # |f| ~ 0: fully responsive
    # Against the random initialisation the same f sits at the bound.
    policy.model.reference.load_state_dict(make_policy(mode="infonce").model.generator.state_dict())
    assert _df_de(policy, batch).median() < 0.1 * policy.config.contrastive.beta


def test_a_students_frozen_reference_is_the_teacher_queried_with_its_denoiser_head():
    policy = make_policy(stage="distill", mode="infonce")
    assert policy.config.generator_contrast_weight > 0
    teacher_calls, student_calls = [], []
    policy.model.teacher.register_forward_hook(lambda m, args, out: teacher_calls.append(torch.equal(args[1], args[2])))
    policy.model.generator.register_forward_hook(lambda m, args, out: student_calls.append(args[2].max().item()))
    policy.model.generator_contrast_loss(policy.model.observation(make_batch(4)), make_batch(4)["action"], None)
    assert teacher_calls == [True]  # g(x, sigma, sigma): in distribution
    assert student_calls == [pytest.approx(policy.config.sigma_min)]  # the student's head that samples


def test_the_unconditional_reference_uses_the_branch_label_dropout_trains():
    conditioned = make_config(mode="binary")
    assert conditioned.contrastive.label_dropout == 0.2  # quality-conditioned: the unconditional branch trains
    assert make_config(mode="binary", contrastive={"label_conditioning": False}).contrastive.label_dropout == 0
    policy = make_policy(mode="binary", contrastive={"reference": "unconditional"})
    assert policy.config.contrastive.label_dropout == 0.2
    conditions = []
    policy.model.generator.register_forward_hook(lambda m, args, out: conditions.append(args[4].clone()))
    with torch.no_grad():
        policy.model.generator_contrast_loss(policy.model.observation(make_batch(4)), make_batch(4)["action"], torch.ones(4))
    expert, reference = conditions[0].chunk(2)  # decoding-style: the scored branch and its reference in one pass
    assert bool((expert == 1).all()) and bool((reference == 0).all())  # (q, present) = dropped
    present = training_condition(policy.config, torch.ones(4000), 4000, "cpu", training=True)[:, 1]
    assert present.mean().item() == pytest.approx(0.8, abs=0.03)


# ------------------------------------------------------------------------------------------------- sigma range
def test_contrast_sigmas_are_log_normal_restricted_to_the_range_without_a_pile_up():
    policy = make_policy(mode="binary")
    torch.manual_seed(0)
    sigma = policy.model.schedule.sample_sigmas_in(20000, -1.2, 1.2, 0.02, 0.5)
    assert sigma.min() >= 0.02 and sigma.max() <= 0.5
    assert (sigma > 0.49).float().mean() < 0.02  # a clamp put about a third of the draws at 0.5
    # the log-normal's shape inside the range: the median of N(-1.2, 1.2) truncated to [log 0.02, log 0.5]
    assert sigma.log().median().item() == pytest.approx(-1.70, abs=0.05)
    seen = []
    policy = make_policy(mode="binary", contrastive={"min_sigma": 1.0, "max_sigma": 2.0})
    policy.model.generator.register_forward_hook(lambda m, args, out: seen.append(args[1]))
    policy.model.generator_contrast_loss(policy.model.observation(make_batch(8)), make_batch(8)["action"], torch.ones(8))
    assert bool(((seen[0] >= 1.0) & (seen[0] <= 2.0)).all())


# -------------------------------------------------------------------------------------------------------- logs
def test_accuracy_and_reward_gap_mean_the_same_for_good_and_bad_samples():
    reward = torch.tensor([[1.0, -1.0], [-1.0, 1.0], [-1.0, 1.0], [1.0, -1.0]])  # own first
    quality = torch.tensor([1.0, 0.0, 1.0, 0.0])  # rows 0, 1 ordered as asked; rows 2, 3 the wrong way
    accuracy = ordering_accuracy(reward, torch.zeros(4).long(), quality >= 0.5)
    assert accuracy.tolist() == [1.0, 1.0, 0.0, 0.0]
    logs = reward_logs(reward, accuracy, quality)
    assert logs["generator_contrast_accuracy_good"] == logs["generator_contrast_accuracy_bad"] == 0.5
    assert logs["reward_gap"] == 0.0 and logs["reward_gap_good"] == logs["reward_gap_bad"] == 0.0
    ordered = reward_logs(reward[:2], accuracy[:2], quality[:2])
    assert ordered["reward_gap_good"] == ordered["reward_gap_bad"] == 2.0  # +2 for both labels when ordered as asked


# ------------------------------------------------------------------------------------------------------ ambient
AMBIENT = {"contrast": "none", "label_conditioning": False}


def test_ambient_weight_keeps_bad_samples_only_at_high_and_optionally_low_noise():
    sigma, quality = torch.tensor([0.05, 0.5, 2.0, 0.05, 0.5, 2.0]), torch.tensor([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    high = make_config(mode="binary", contrastive={"ambient_sigma_min": 1.0, **AMBIENT})
    assert ambient_weight(high, sigma, quality).tolist() == [0, 0, 1, 1, 1, 1]
    both = make_config(mode="binary", contrastive={"ambient_sigma_min": 1.0, "ambient_sigma_max_low": 0.1, **AMBIENT})
    assert ambient_weight(both, sigma, quality).tolist() == [1, 0, 1, 1, 1, 1]
    assert ambient_weight(make_config(mode="binary"), sigma, quality) == 1.0


@pytest.mark.parametrize("stage", ["teacher", "distill"])
def test_ambient_drops_bad_samples_from_the_imitation_loss_below_the_threshold(stage):
    batch = make_batch(8)
    bad = batch["quality.label"] == 0

    def per_sample(**ambient) -> torch.Tensor:
        policy = make_policy(stage=stage, mode="binary", contrastive=AMBIENT | ambient)
        torch.manual_seed(1)
        return policy.forward(batch, reduction="none")[0]

    plain, never = per_sample(), per_sample(ambient_sigma_min=80.0)  # sigma_max: (almost) no bad level counts
    assert torch.equal(never[~bad], plain[~bad]) and bool((plain[bad] > 0).all())
    # a student's CTM start time t is on the Karras grid, whose top (1 draw in 79) is sigma_max itself
    assert (never[bad] == 0).sum() >= (4 if stage == "teacher" else 3)
    low = per_sample(ambient_sigma_min=80.0, ambient_sigma_max_low=79.0)  # the low-noise variant keeps them
    assert torch.allclose(low, plain)


def test_in_range_ambient_sigmas_redraw_only_the_bad_samples_inside_the_range():
    config = make_config(mode="binary", contrastive={"ambient_sigma_min": 1.0, "ambient_sigmas": "in_range", **AMBIENT})
    schedule = make_policy(mode="binary").model.schedule
    quality = torch.tensor([0.0, 1.0]).repeat(2000)
    torch.manual_seed(0)
    sigma = schedule.sample_training_sigmas(4000, config.p_mean, config.p_std)
    drawn = ambient_sigmas(config, schedule, sigma, quality)
    bad = quality == 0
    assert torch.equal(drawn[~bad], sigma[~bad])  # good rows keep their draws
    assert bool((drawn[bad] >= 1.0).all()) and bool((drawn[bad] <= schedule.sigma_max).all())
    assert (sigma[bad] < 1.0).float().mean() > 0.6  # masked, most bad draws would have been dropped
    assert bool((ambient_weight(config, drawn, quality) == 1).all())  # so every row trains
    masked = make_config(mode="binary", contrastive={"ambient_sigma_min": 1.0, **AMBIENT})
    assert ambient_sigmas(masked, schedule, sigma, quality) is sigma


@pytest.mark.parametrize("stage", ["teacher", "distill"])
def test_in_range_ambient_trains_every_bad_sample_in_the_denoising_loss(stage):
    batch = make_batch(8)
    bad = batch["quality.label"] == 0

    def per_sample(sigmas: str) -> torch.Tensor:
        policy = make_policy(stage=stage, mode="binary",
                             contrastive=AMBIENT | {"ambient_sigma_min": 40.0, "ambient_sigmas": sigmas})  # fmt: skip
        torch.manual_seed(1)
        return policy.forward(batch, reduction="none")[0]

    masked, in_range = per_sample("masked"), per_sample("in_range")
    assert (masked[bad] == 0).sum() >= 2  # sigma >= 40 is (almost) never drawn: most bad rows train nothing
    assert bool((in_range[bad] > 0).all())  # every bad row's denoising level lies in [40, sigma_max]


def test_in_range_ambient_sigmas_need_the_range():
    with pytest.raises(InvalidFlag, match="ambient_sigmas"):
        make_config(mode="binary", contrastive={"ambient_sigmas": "in_range", **AMBIENT})
    with pytest.raises(InvalidFlag, match="ambient_sigmas"):
        make_config(mode="binary", contrastive={"ambient_sigmas": "in_range", "ambient_sigma_min": 1.0,
                                                "ambient_sigma_max_low": 0.1, **AMBIENT})  # fmt: skip
    with pytest.raises(InvalidFlag, match="masked"):
        make_config(mode="binary", contrastive={"ambient_sigmas": "everywhere", "ambient_sigma_min": 1.0, **AMBIENT})


AMBIENT_GUIDANCE = {"contrast": "none", "ambient_sigma_min": 1.0, "ambient_guidance": True, "guidance_weight": 2.0}


@pytest.mark.parametrize("stage", ["teacher", "distill"])
def test_ambient_guidance_trains_bad_rows_as_good_above_the_threshold_and_as_bad_below(stage):
    config = make_config(stage=stage, mode="binary", contrastive=AMBIENT_GUIDANCE)
    sigma = torch.tensor([0.05, 2.0, 0.05, 2.0, 0.05, 2.0])
    quality = torch.tensor([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])
    condition = torch.stack([quality, torch.tensor([1.0, 1.0, 1.0, 1.0, 0.0, 0.0])], dim=-1)  # last two dropped
    trained = ambient_condition(config, condition, sigma, quality)
    assert trained.tolist() == [[0, 1], [1, 1], [1, 1], [1, 1], [0, 0], [0, 0]]
    weight = ambient_weight(config, sigma, quality, trained).tolist()
    # A teacher trains its bad branch below the threshold; dropped (unconditional) rows and a student keep the mask.
    assert weight == ([1, 1, 1, 1, 0, 1] if stage == "teacher" else [0, 1, 1, 1, 0, 1])
    plain = make_config(stage=stage, mode="binary", contrastive={**AMBIENT, "ambient_sigma_min": 1.0})
    assert ambient_condition(plain, condition, sigma, quality) is condition
    assert ambient_weight(plain, sigma, quality, condition).tolist() == [0, 1, 1, 1, 0, 1]


def test_ambient_guidance_in_the_teachers_loss_conditions_each_draw_by_its_noise_level():
    policy = make_policy(mode="binary", contrastive={**AMBIENT_GUIDANCE, "label_dropout": 0.0})
    seen = []
    policy.model.generator.register_forward_hook(lambda m, args, out: seen.append((args[1].clone(), args[4].clone())))
    batch = make_batch(8)
    bad = (batch["quality.label"] == 0).repeat_interleave(policy.config.noise_samples_per_item)
    losses = policy.forward(batch, reduction="none")[0]
    (sigma, condition), = seen
    high = sigma >= 1.0
    assert bool((condition[~bad] == 1).all())  # good rows: the good branch at every level
    assert bool((condition[bad & high] == 1).all()) and bool((condition[bad & ~high, 0] == 0).all())
    assert bad.any() and (bad & ~high).any() and bool((losses > 0).all())  # no bad row is dropped


def test_ambient_guidance_guides_only_below_the_threshold():
    policy = make_policy(mode="binary", contrastive=AMBIENT_GUIDANCE)
    model, obs = policy.model, policy.model.observation(make_batch(2))
    model.ema.load_state_dict({k: v + 0.05 * torch.randn_like(v) for k, v in model.ema.state_dict().items()})
    x, sigma = torch.randn(2, 16, 2), torch.tensor([0.3, 3.0])
    guided = guided_denoiser(policy.config, model.ema, obs, 2.0)(x, sigma)
    with torch.no_grad():
        good = model.ema(x, sigma, sigma, obs, torch.ones(2, 2))
        bad = model.ema(x, sigma, sigma, obs, torch.tensor([[0.0, 1.0]]).expand(2, 2))
    assert torch.allclose(guided[1], good[1], atol=1e-6)  # sigma >= ambient_sigma_min: the good branch alone
    assert torch.allclose(guided[0], good[0] + 2.0 * (good[0] - bad[0]), atol=1e-6)
    assert not torch.allclose(good[0], bad[0])


def test_ambient_guidance_needs_its_range_and_a_conditioned_generator():
    make_config(mode="binary", contrastive=AMBIENT_GUIDANCE)  # valid: guidance queries the bad branch where trained
    for bad, flag in (({"ambient_sigma_min": None}, "ambient_guidance"),
                      ({"label_conditioning": False}, "ambient_guidance"),
                      ({"ambient_sigmas": "in_range"}, "ambient_guidance"),
                      ({"ambient_sigma_max_low": 0.1}, "ambient_guidance"),
                      ({"contrast": "generator"}, "null with the amateur branch queried")):  # fmt: skip
        with pytest.raises(InvalidFlag, match=flag):
            make_config(mode="binary", contrastive={**AMBIENT_GUIDANCE, **bad})


def test_label_conditioning_without_contrast_decodes_one_candidate_and_reads_labels():
    config = make_config(mode="binary", num_candidates=None, contrastive={"contrast": "none"})
    assert config.decoding.num_candidates == 1 and not config.uses_contrast and config.uses_quality_condition
    policy = make_policy(mode="binary", contrastive={"contrast": "none"})
    _, logs = policy.forward(make_batch(4))
    assert set(logs) == {"dsm_loss"}


# ----------------------------------------------------------------------------------------------------- guidance
class _Affine(torch.nn.Module):
    """A fake EDM denoiser: D(x, t, s | obs, (q, present)) = x * (1 + q) + present."""

    def forward(self, x, t, s, obs, quality):
        return x * (1 + quality[:, :1, None]) + quality[:, 1:, None]


def test_the_guided_denoiser_is_good_plus_w_times_good_minus_bad():
    config = make_config(mode="binary")
    x, sigma, obs = torch.randn(3, 16, 2), torch.ones(3), torch.zeros(3, 4)
    good, bad = x * 2 + 1, x + 1
    assert torch.allclose(guided_denoiser(config, _Affine(), obs, 1.5)(x, sigma), good + 1.5 * (good - bad))
    assert torch.equal(guided_denoiser(config, _Affine(), obs, 0.0)(x, sigma), good)


def test_without_guidance_both_distill_terms_equal_separate_passes_draw_for_draw():
    """w = 0: the distill terms, whose DSM pass and student jump are one batched generator pass, equal DSM and CTM
    computed with a pass each (DSM under the samples' own conditions; the CTM's student, EMA target and teacher
    all under "good", bad-labelled samples too)."""
    policy = make_policy(stage="distill", mode="binary")
    policy.eval()  # no label dropout draw
    batch = make_batch(4)
    obs, x0, k = policy.model.observation(batch), batch["action"], policy.config.noise_samples_per_item
    passes = []
    hook = policy.model.generator.register_forward_hook(lambda module, args, out: passes.append(args[0].shape[0]))
    torch.manual_seed(3)
    terms = policy.model.imitation_terms(obs, x0, batch["quality.label"])
    hook.remove()
    assert passes == [2 * 4 * k]  # one pass with gradients, over both inputs
    cond = torch.stack([batch["quality.label"], torch.ones(4)], dim=-1).repeat_interleave(k, 0)
    obs_k, x0_k = obs.repeat_interleave(k, 0), x0.repeat_interleave(k, 0)
    torch.manual_seed(3)
    sigma = policy.model.schedule.sample_training_sigmas(4 * k, policy.config.p_mean, policy.config.p_std)
    x_sigma = noised(x0_k, sigma)
    times = policy.model.schedule.sample_ctm_triplet(4 * k, "uniform")
    x_t = noised(x0_k, times[0])
    dsm = dsm_loss(policy.model.generator(x_sigma, sigma, sigma, obs_k, cond), x0_k, sigma, policy.model.huber_c, policy.model.schedule)
    good = torch.ones(4 * k, 2)
    ctm = ctm_loss(
        policy.model.generator(x_t, times[0], times[2], obs_k, good), x_t, lambda x, t, s: policy.model.ema(x, t, s, obs_k, good),
        lambda x, s: policy.model.teacher(x, s, s, obs_k, good), times, policy.model.schedule, policy.model.huber_c,
        policy.config.ctm_teacher_steps,
    )  # fmt: skip
    assert torch.allclose(terms["dsm_loss"], dsm.reshape(4, k).mean(1), rtol=1e-5, atol=1e-7)
    assert torch.allclose(terms["ctm_loss"], ctm.reshape(4, k).mean(1), rtol=1e-5, atol=1e-7)


def test_the_ctm_target_solves_the_guided_teacher_ode():
    batch = make_batch(4)
    losses, calls = {}, []
    for weight in (0.0, 2.0):
        policy = make_policy(stage="distill", mode="binary", contrastive={"guidance_weight": weight})
        policy.model.teacher.load_state_dict({k: v + 0.05 * torch.randn_like(v) for k, v in policy.model.ema.state_dict().items()})
        policy.model.teacher.register_forward_hook(lambda m, args, out, w=weight: calls.append((w, args[4].clone())))
        torch.manual_seed(3)
        losses[weight] = policy.model.imitation_terms(policy.model.observation(batch), batch["action"], batch["quality.label"])
    guided = [cond for w, cond in calls if w == 2.0]
    n = 4 * make_config().noise_samples_per_item
    # the DSM target (tests/test_minority_good.py), then two calls per Heun step, each over both branches
    assert len(guided) == 1 + 2 * make_config().ctm_teacher_steps and all(c.shape[0] == 2 * n for c in guided)
    assert bool((guided[1][:n] == 1).all()) and bool((guided[1][n:, 0] == 0).all())  # good rows, then bad rows
    assert not torch.allclose(losses[0.0]["ctm_loss"], losses[2.0]["ctm_loss"])


def test_the_teachers_sampler_is_guided():
    chunks, calls = {}, []
    for weight in (0.0, 1.0):
        policy = make_policy(mode="binary", contrastive={"guidance_weight": weight}, teacher_inference_steps=2)
        policy.eval()
        policy.model.ema.register_forward_hook(lambda m, args, out, w=weight: calls.append((w, args[0].shape[0])))
        torch.manual_seed(4)
        chunks[weight] = policy.model.generate_chunk(make_batch(2))
    assert {b for w, b in calls if w == 0.0} == {2} and {b for w, b in calls if w == 1.0} == {4}
    assert not torch.allclose(chunks[0.0], chunks[1.0])


def test_head_queries_the_one_step_or_the_denoiser_head():
    policy = make_policy(stage="distill")
    seen = []
    policy.model.ema.register_forward_hook(lambda m, args, out: seen.append((args[1].clone(), args[2].clone())))
    x, sigma, obs = torch.randn(2, 16, 2), torch.full((2,), 0.5), policy.model.observation(make_batch(2))
    Head(policy.model.ema, one_step=True)(x, sigma, obs, torch.zeros(2, 2))
    Head(policy.model.ema)(x, sigma, obs, torch.zeros(2, 2))
    assert torch.equal(seen[0][1], torch.full((2,), policy.config.sigma_min)) and torch.equal(*seen[1])
