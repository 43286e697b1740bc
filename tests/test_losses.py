"""Loss terms on hand-made tensors, and the gradients that must (not) flow."""

import math

import pytest
import torch

from lerobot_contrastive.policy.contrast import sample_weights
from lerobot_contrastive.policy.losses import ctm_loss, implicit_reward, noised, quality_contrastive_loss
from lerobot_contrastive.policy.networks import Critic
from tests.policy_helpers import make_batch, make_policy, train_on_bad_chunks


def _log_softmax_diag(logits: list[list[float]]) -> list[float]:
    out = []
    for i, row in enumerate(logits):
        out.append(row[i] - math.log(sum(math.exp(v) for v in row)))
    return out


LOGITS = [[2.0, 0.0, -1.0], [0.5, 1.0, 0.0], [0.0, 3.0, -2.0]]


def test_infonce_matches_hand_computation():
    """mode=infonce trains the contrastive loss with every quality 1 (the target `Contrast` gives it)."""
    expected = [-v for v in _log_softmax_diag(LOGITS)]
    assert quality_contrastive_loss(torch.tensor(LOGITS), torch.ones(3)).tolist() == pytest.approx(expected, rel=1e-6)


def test_binary_loss_pulls_good_and_pushes_bad():
    pull = [-v for v in _log_softmax_diag(LOGITS)]
    push = [-v for v in _log_softmax_diag([[-v for v in row] for row in LOGITS])]
    got = quality_contrastive_loss(torch.tensor(LOGITS), torch.tensor([1.0, 0.0, 1.0]))
    assert got.tolist() == pytest.approx([pull[0], push[1], pull[2]], rel=1e-6)


def test_continuous_loss_weights_both_terms_by_the_score():
    pull = [-v for v in _log_softmax_diag(LOGITS)]
    push = [-v for v in _log_softmax_diag([[-v for v in row] for row in LOGITS])]
    q = [0.25, 0.5, 0.9]
    got = quality_contrastive_loss(torch.tensor(LOGITS), torch.tensor(q))
    assert got.tolist() == pytest.approx(
        [qi * a + (1 - qi) * b for qi, a, b in zip(q, pull, push, strict=False)], rel=1e-6
    )


def test_binary_loss_is_lower_when_f_is_high_on_good_and_low_on_bad():
    good = torch.tensor([1.0, 1.0, 0.0, 0.0])
    aligned = torch.diag(torch.tensor([3.0, 3.0, -3.0, -3.0]))  # f high on own good chunks, low on own bad
    reversed_ = -aligned
    assert quality_contrastive_loss(aligned, good).mean() < quality_contrastive_loss(reversed_, good).mean()


def test_flipping_labels_flips_the_gradient_sign_of_the_critics_last_layer():
    torch.manual_seed(0)
    critic = Critic(obs_dim=4, chunk_dim=6, hidden_dims=(8,))
    obs, chunks = torch.randn(5, 4), torch.randn(5, 3, 2)
    candidates = chunks.unsqueeze(0).expand(5, 5, 3, 2)

    def last_layer_grad(labels: torch.Tensor) -> torch.Tensor:
        critic.zero_grad()
        quality_contrastive_loss(critic(obs, candidates), labels).sum().backward()
        return critic.net[-1].weight.grad.flatten().clone()

    # On the critic's output: a good label pushes every f(s_i, a_i) up, a bad one pushes it down.
    logits = critic(obs, candidates).detach().requires_grad_(True)
    for labels, sign in ((torch.ones(5), -1), (torch.zeros(5), 1)):
        (grad,) = torch.autograd.grad(quality_contrastive_loss(logits, labels).sum(), logits)
        assert bool((grad.diagonal().sign() == sign).all())
    # While f is constant over the candidates (zero last layer), push is pull with f -> -f on the own pairs alone:
    # it leaves f on the other candidates (other states' chunks), which pull lowers.
    torch.nn.init.zeros_(critic.net[-1].weight)
    logits, ones = critic(obs, candidates).detach().requires_grad_(True), torch.ones(5)
    good, bad = (torch.autograd.grad(quality_contrastive_loss(logits, q).sum(), logits)[0] for q in (ones, 0 * ones))
    own = torch.eye(5, dtype=torch.bool)
    assert torch.allclose(bad, -good * own, atol=1e-6) and bool((good[~own] > 0).all())
    assert last_layer_grad(torch.zeros(5)).abs().sum() > 0


def test_ctm_term_changes_the_student_weights():
    """The Consistency Policy code once computed CTM under no_grad (a no-op); here gradients must flow."""
    policy = make_policy(stage="distill")
    batch = make_batch(4)
    obs, x0, cond = policy.model.observation(batch), batch["action"], torch.zeros(4, 2)
    times = policy.model.schedule.sample_ctm_triplet(4, "uniform")
    x_t = noised(x0, times[0])
    loss = ctm_loss(
        policy.model.generator(x_t, times[0], times[2], obs, cond), x_t,
        lambda x, t, s: policy.model.ema(x, t, s, obs, cond),
        lambda x, sigma: policy.model.teacher(x, sigma, sigma, obs, cond),
        times, policy.model.schedule, policy.model.huber_c, 2,
    ).mean()  # fmt: skip
    loss.backward()
    grads = [p.grad for p in policy.model.generator.parameters() if p.grad is not None]
    assert grads and sum(g.abs().sum() for g in grads) > 0
    assert all(p.grad is None for p in policy.model.ema.parameters())  # the EMA target is not trained
    assert all(p.grad is None for p in policy.model.teacher.parameters())

    before = [p.detach().clone() for p in policy.model.generator.parameters()]
    torch.optim.SGD(policy.model.generator.parameters(), lr=1e-2).step()
    assert any(not torch.equal(b, p) for b, p in zip(before, policy.model.generator.parameters(), strict=False))


@pytest.mark.parametrize(("jump", "steps"), [("neighbour", 1), ("uniform", 3)])
def test_ctm_target_solves_the_teacher_ode_with_the_configured_steps(jump, steps):
    policy = make_policy(stage="distill", ctm_jump=jump, ctm_teacher_steps=steps)
    calls = []
    policy.model.teacher.register_forward_hook(lambda module, args, out: calls.append(args[1].clone()))
    policy.forward(make_batch(4))
    assert len(calls) == 2 * steps  # Heun: two teacher passes per step
    first, last = calls[0], calls[-1]
    index = {round(v, 4): i for i, v in enumerate(policy.model.schedule.sigmas.tolist())}
    if jump == "neighbour":  # the target's one step lands on the next grid bin
        assert all(round(v, 4) in index for v in last.tolist())
    assert bool((last < first).all())


def _losses_for_labels_and_flipped_labels(policy) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """The policy's loss on a batch and on the same batch with every label and score flipped, same noise."""
    batch = make_batch(8)
    flipped = dict(batch, **{"quality.label": 1 - batch["quality.label"], "quality.score": 1 - batch["quality.score"]})
    torch.manual_seed(1)
    loss, logs = policy.forward(batch)
    torch.manual_seed(1)
    return loss, policy.forward(flipped)[0], logs


def test_mode_off_ignores_labels():
    loss, flipped_loss, _ = _losses_for_labels_and_flipped_labels(make_policy(mode="off"))
    assert torch.equal(loss, flipped_loss)


@pytest.mark.parametrize("mode", ["binary", "continuous"])
@pytest.mark.parametrize(
    ("contrast", "terms"),
    [
        ("generator", {"generator_contrast_loss", "generator_contrast_accuracy", "reward_good", "reward_bad"}),
        ("critic", {"critic_loss", "critic_accuracy"}),
    ],
)
def test_contrastive_modes_depend_on_labels(mode, contrast, terms):
    policy = make_policy(mode=mode, contrastive={"contrast": contrast})
    loss, flipped_loss, logs = _losses_for_labels_and_flipped_labels(policy)
    assert not torch.allclose(loss, flipped_loss)
    assert {"dsm_loss"} | terms <= set(logs)


@pytest.mark.parametrize(("distill_weight", "trained"), [(None, False), (0.1, True)])
def test_a_student_trains_the_generators_contrast_only_with_a_distill_weight(distill_weight, trained):
    policy = make_policy(stage="distill", mode="binary", contrastive={"distill_generator_weight": distill_weight})
    policy.model.teacher.load_state_dict(policy.model.ema.state_dict())
    _, logs = policy.forward(make_batch(8))
    assert ("generator_contrast_loss" in logs) == trained and "ctm_loss" in logs


def test_forward_reduction_none_gives_one_loss_per_sample():
    policy = make_policy(
        stage="distill", mode="binary", contrastive={"contrast": "both", "distill_generator_weight": 0.1}
    )
    per_sample, logs = policy.forward(make_batch(6), reduction="none")
    assert per_sample.shape == (6,)
    assert {"dsm_loss", "ctm_loss", "generator_contrast_loss", "critic_loss"} <= set(logs)


def test_quality_weighted_loss_downweights_bad_demos():
    batch = make_batch(8)
    weighted = make_policy(
        mode="binary", contrastive={"quality_weighted_loss": True, "label_conditioning": False, "contrast": "critic"}
    )
    weighted.model.critic = None  # compare the generator's denoising loss alone
    torch.manual_seed(1)
    per_sample, _ = weighted.forward(batch, reduction="none")
    bad = batch["quality.label"] == 0
    unweighted = make_policy(mode="binary", contrastive={"label_conditioning": False, "contrast": "critic"})
    unweighted.model.critic = None
    torch.manual_seed(1)
    plain, _ = unweighted.forward(batch, reduction="none")
    mean_weight = (~bad).float().mean() + 0.1 * bad.float().mean()  # min_sample_weight = 0.1
    assert torch.allclose(per_sample[bad], 0.1 * plain[bad] / mean_weight, rtol=1e-4)
    assert torch.allclose(per_sample[~bad], plain[~bad] / mean_weight, rtol=1e-4)


@pytest.mark.parametrize("n_good", [1, 2, 6, 8])
def test_quality_weights_mean_the_same_at_any_mix(n_good):
    """A batch whose samples all have the same imitation loss keeps that loss whatever its share of bad samples."""
    config = make_policy(mode="binary", contrastive={"quality_weighted_loss": True}).config
    quality = torch.tensor([1.0] * n_good + [0.0] * (8 - n_good))
    weights = sample_weights(config, quality)
    assert torch.allclose((weights * 2.5).mean(), torch.tensor(2.5))
    assert torch.allclose(weights[0] / weights[-1], torch.tensor(10.0 if n_good < 8 else 1.0))  # good : bad = 1 : 0.1
    assert sample_weights(make_policy(mode="binary").config, quality) is None  # off by default


def test_sampled_negatives_join_the_critic_candidates():
    policy = make_policy(mode="binary", contrastive={"contrast": "critic", "critic_sampled_negatives": 3})
    calls = []
    policy.model.ema.register_forward_hook(lambda module, args, out: calls.append(args[0].shape[0]))
    loss, logs = policy.forward(make_batch(4))
    assert torch.isfinite(loss) and calls == [4 * 3] * policy.config.teacher_inference_steps * 2


def test_implicit_reward_is_bounded_and_its_push_saturates():
    reference = torch.zeros(4)
    error = torch.tensor([0.0, 0.05, 1.0, 10.0], requires_grad=True)  # 0 .. far worse than the reference
    reward = implicit_reward(error, reference, beta=20.0, bound=2.0)
    assert reward.tolist() == pytest.approx([2 * math.tanh(-20 * e / 2) for e in (0.0, 0.05, 1.0, 10.0)], rel=1e-6)
    assert bool((reward.abs() < 2.0 + 1e-6).all())
    (grad,) = torch.autograd.grad(reward.sum(), error)
    assert grad[0] == pytest.approx(-20.0) and abs(grad[3]) < 1e-6  # linear near the reference, flat far from it


def _own_reward_gap_after_contrast_training(labels: torch.Tensor) -> float:
    """Mean f(s, a) of each sample's own chunk on the samples labelled good minus on those labelled bad in
    `make_batch` (alternating), after 20 Adam steps on the generator's contrast loss with `labels`."""
    torch.manual_seed(0)
    policy = make_policy(mode="binary")
    batch = make_batch(8)
    obs, x0, good = policy.model.observation(batch), batch["action"], batch["quality.label"] == 1
    optimizer = torch.optim.Adam(policy.model.generator.parameters(), lr=1e-3)
    for step in range(20):
        loss = policy.model.generator_contrast_loss(obs, x0, labels)[0].mean()
        optimizer.zero_grad()
        loss.backward()
        if step == 0:
            assert policy.model.critic is None and all(p.grad is None for p in policy.model.ema.parameters())
            assert sum(p.grad.abs().sum() for p in policy.model.generator.parameters() if p.grad is not None) > 0
        optimizer.step()
    torch.manual_seed(3)
    own = torch.stack([policy.model.generator_contrast_loss(obs, x0, labels)[2][:, 0] for _ in range(8)]).mean(0)
    return (own[good].mean() - own[~good].mean()).item()


def test_the_generators_contrast_pulls_good_chunks_up_and_pushes_bad_ones_down():
    """The contrastive gradient reaches the generator: its own reward f separates chunks by their labels."""
    labels = make_batch(8)["quality.label"]
    assert _own_reward_gap_after_contrast_training(labels) > 0
    assert _own_reward_gap_after_contrast_training(1 - labels) < 0


@pytest.mark.slow
def test_pushing_bad_chunks_away_does_not_wreck_the_denoising_loss():
    """With the default (amateur) reference the push saturates; a moving EMA reference lets it drift. At full
    weight (1, ten times the default), the worst case for the denoising loss."""
    steps = 100
    plain = train_on_bad_chunks({"generator_weight": 0.0}, steps)
    pushed = train_on_bad_chunks({"generator_weight": 1.0}, steps)
    assert pushed["reward_own"] < -1.0  # the bad chunks were pushed away (bound 2) ...
    # ... and denoising them under their own condition still works
    ema = {"label_conditioning": False, "reference": "ema"}
    plain_ema = train_on_bad_chunks({**ema, "generator_weight": 0.0}, steps)
    drifted = train_on_bad_chunks({**ema, "generator_weight": 1.0}, steps)
    # seeded runs: the amateur's push costs ~1.17x the DSM loss, the EMA's ~1.84x
    assert drifted["dsm_loss"] / plain_ema["dsm_loss"] > 1.5 > pushed["dsm_loss"] / plain["dsm_loss"]


def _train(policy, batch: dict, steps: int, clip: float) -> list[float]:
    """`steps` steps of lerobot-train's update (AdamW over `get_optim_params`, lr 1e-3, the norm of every
    parameter's gradient clipped together); the critic loss of each step."""
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-3)
    losses = []
    for _ in range(steps):
        optimizer.zero_grad()
        loss, logs = policy.forward(batch)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), clip)
        optimizer.step()
        losses.append(logs.get("critic_loss"))
    return losses


def test_a_critic_leaves_the_generators_training_as_it_is():
    """contrast=critic beside the ambient recipe: the generator after training is the one trained without the
    critic, though the clip acts on every parameter together (6: above the generator's gradient norm, ~4, and
    below the critic's unscaled one, ~26 at this weight) and the critic is initialised from the same random
    stream."""
    ambient = {"ambient_sigma_min": 0.5, "label_conditioning": False}
    batch = make_batch(8)
    weights = {}
    for contrast in ("none", "critic"):
        policy = make_policy(mode="binary", contrastive=ambient | {"contrast": contrast, "critic_weight": 10.0})
        torch.manual_seed(1)
        _train(policy, batch, steps=5, clip=6.0)
        weights[contrast] = torch.cat([p.detach().flatten() for p in policy.model.generator.parameters()])
    assert torch.allclose(weights["none"], weights["critic"], rtol=0, atol=1e-6)


def test_the_critic_learns_with_its_scaled_gradients():
    policy = make_policy(mode="binary", contrastive={"contrast": "critic"})
    losses = _train(policy, make_batch(8), steps=30, clip=10.0)
    assert losses[-1] < 0.8 * losses[0]
