"""Contrastive decoding: consensus filter, contrastive pick, one generator call, determinism."""

import pytest
import torch

from lerobot_contrastive.policy.decoding import consensus_density, contrastive_pick, plausible_mask
from tests.policy_helpers import make_batch, make_config, make_policy


def _cluster_with_outlier(n: int = 8) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    candidates = torch.randn(1, n, 16, 2, generator=g) * 0.05
    candidates[0, -1] += 3.0  # far from the consensus of the others
    return candidates


def test_critic_preference_picks_that_candidate():
    candidates = _cluster_with_outlier()
    scores = torch.zeros(1, 8)
    scores[0, 3] = 5.0
    picked, info = contrastive_pick(candidates, scores, alpha=0.1)
    assert info["chosen"].item() == 3
    assert torch.equal(picked[0], candidates[0, 3])


def test_plausibility_constraint_removes_an_outlier_the_critic_likes():
    candidates = _cluster_with_outlier()
    scores = torch.zeros(1, 8)
    scores[0, -1] = 100.0  # the critic loves the outlier
    scores[0, 2] = 1.0
    mask, density = plausible_mask(candidates, alpha=0.1)
    assert not mask[0, -1] and mask[0, :-1].all()
    _, info = contrastive_pick(candidates, scores, alpha=0.1)
    assert info["chosen"].item() == 2


@pytest.mark.parametrize("n", [3, 4, 16])
def test_an_injected_outlier_is_removed_and_normal_candidates_are_kept(n):
    """+1.0 per dimension among candidates of spread 0.1: the bandwidth from the other candidates removes it (the
    former bandwidth, the median pairwise distance including the candidate's own, never did at N = 3)."""
    g = torch.Generator().manual_seed(n)
    clean = torch.rand(200, 1, 16, 2, generator=g) + 0.1 * torch.randn(200, n, 16, 2, generator=g)
    with_outlier = clean.clone()
    with_outlier[:, 0] += 1.0
    mask = plausible_mask(with_outlier, alpha=0.1)[0]
    assert not mask[:, 0].any() and mask[:, 1:].all()
    assert plausible_mask(clean, alpha=0.1)[0].all()


def test_two_candidates_cannot_outvote_each_other():
    candidates = torch.zeros(1, 2, 16, 2)
    candidates[0, 1] += 3.0
    assert plausible_mask(candidates, alpha=0.1)[0].all()


def test_density_is_uniform_for_identical_candidates_and_single_sample():
    same = torch.ones(2, 5, 4, 2)
    assert torch.allclose(consensus_density(same), torch.ones(2, 5))
    assert torch.equal(consensus_density(torch.randn(3, 1, 4, 2)), torch.ones(3, 1))


def _count_generator_calls(policy) -> list[int]:
    calls = []
    policy.model.ema.register_forward_hook(lambda module, args, out: calls.append(args[0].shape[0]))
    return calls


@pytest.mark.parametrize("score", ["critic", "generator", "both"])
def test_n_candidates_cost_one_generator_call(score):
    contrast = {"critic": "critic", "generator": "generator", "both": "both"}[score]
    policy = make_policy(
        stage="distill", mode="binary", num_candidates=16, contrastive={"contrast": contrast},
        score=None if score != "both" else "both",
    )  # fmt: skip
    assert policy.config.decoding.score == score  # by default the score follows what is trained
    policy.eval()
    calls, teacher_calls = _count_generator_calls(policy), []
    policy.model.teacher.register_forward_hook(lambda module, args, out: teacher_calls.append(args[0].shape[0]))
    chunk = policy.model.generate_chunk(make_batch(1))
    assert chunk.shape == (1, 16, 2)
    # one batched pass of the student draws all 16 candidates; the generator's f adds one batched pass of the
    # expert and its reference, the amateur (the default reference of a quality-conditioned generator), made by
    # the teacher, whose f the student does not retrain by default.
    draws = policy.config.decoding.score_draws  # noise draws of the score, batched into the same pass
    assert calls == [16] and teacher_calls == ([] if score == "critic" else [2 * 16 * draws])
    assert set(policy.model.last_decoding) == {"scores", "density", "plausible", "chosen"}
    assert policy.model.last_decoding["scores"].shape == (1, 16)


def test_the_generator_score_averages_score_draws_noise_draws_in_one_pass():
    policy = make_policy(stage="distill", mode="binary", num_candidates=4)
    policy.eval()
    obs = policy.model.observation(make_batch(2), inference=True)
    candidates = torch.rand(2, 4, 16, 2) * 2 - 1
    teacher_calls = []
    policy.model.teacher.register_forward_hook(lambda module, args, out: teacher_calls.append(args[0].shape[0]))

    def spread(draws: int) -> float:
        policy.config.decoding.score_draws = draws
        torch.manual_seed(0)
        with torch.no_grad():  # as in generate_chunk
            scores = torch.stack([policy.model.contrast_scores(obs, candidates) for _ in range(12)])
        return scores.std(dim=0).mean().item()

    single, averaged = spread(1), spread(16)
    assert teacher_calls[-1] == 2 * 4 * 2 * 16  # expert + amateur of B * N candidates per draw, one call
    assert averaged < 0.5 * single  # ~ 1 / sqrt(16)


def test_decoding_is_deterministic_under_a_seed():
    policy = make_policy(stage="distill", mode="binary", num_candidates=16)
    policy.eval()
    batch = make_batch(2)
    torch.manual_seed(7)
    a = policy.model.generate_chunk(batch)
    torch.manual_seed(7)
    b = policy.model.generate_chunk(batch)
    torch.manual_seed(8)
    c = policy.model.generate_chunk(batch)
    assert torch.equal(a, b) and not torch.equal(a, c)


def test_default_number_of_candidates_depends_on_the_mode():
    from lerobot_contrastive.policy.configuration_contrastive_consistency import DEFAULT_NUM_CANDIDATES

    assert make_config(mode="binary", num_candidates=None).decoding.num_candidates == DEFAULT_NUM_CANDIDATES
    assert make_config(mode="off", num_candidates=None).decoding.num_candidates == 1


def test_generator_score_with_the_teacher_as_reference_calls_the_teacher_once():
    policy = make_policy(stage="distill", mode="binary", num_candidates=8, contrastive={"reference": "frozen"})
    policy.eval()
    calls, teacher_calls = _count_generator_calls(policy), []
    policy.model.teacher.register_forward_hook(lambda module, args, out: teacher_calls.append(args[0].shape[0]))
    policy.model.generate_chunk(make_batch(1))
    draws = policy.config.decoding.score_draws
    assert calls == [8, 8 * draws] and teacher_calls == [8 * draws]


def test_a_student_that_does_not_train_the_contrast_scores_with_its_teachers_f():
    """Default binary student (amateur reference, distill_generator_weight 0): the teacher's denoiser scores the
    candidates, so changing the teacher changes the scores and changing the student's EMA does not."""
    policy = make_policy(stage="distill", mode="binary", num_candidates=4)
    assert policy.config.contrastive.distill_generator_weight == 0 and policy.config.scores_with_teacher
    policy.eval()
    obs = policy.model.observation(make_batch(2), inference=True)
    candidates = torch.rand(2, 4, 16, 2) * 2 - 1

    def scores() -> torch.Tensor:
        torch.manual_seed(3)
        return policy.model.contrast_scores(obs, candidates)

    before = scores()
    with torch.no_grad():
        for p in policy.model.ema.parameters():
            p.add_(0.1 * torch.randn_like(p))
    assert torch.equal(scores(), before)
    with torch.no_grad():
        for p in policy.model.teacher.parameters():
            p.add_(0.1 * torch.randn_like(p))
    assert not torch.allclose(scores(), before)


def test_the_distill_stage_weight_follows_the_reference():
    assert make_config(mode="binary").contrastive.distill_generator_weight == 0  # amateur: the teacher scores
    infonce = make_config(mode="infonce", contrastive={"generator_weight": 0.3})  # frozen: the student trains f
    assert infonce.contrastive.reference == "frozen" and infonce.contrastive.distill_generator_weight == 0.3
    assert not make_config(mode="binary").scores_with_teacher  # a teacher scores with its own f
