"""Noise schedule, EDM scalings, CTM boundary condition and the Heun teacher step."""

import pytest
import torch

from lerobot_contrastive.policy.karras import KarrasSchedule, ctm_transition, heun_step, pseudo_huber
from tests.policy_helpers import make_batch, make_policy


@pytest.fixture
def schedule() -> KarrasSchedule:
    return KarrasSchedule(sigma_min=0.02, sigma_max=80.0, sigma_data=0.5, rho=7.0, num_bins=80)


def test_karras_grid_runs_from_sigma_max_to_sigma_min(schedule):
    s = schedule.sigmas
    assert len(s) == 80
    assert s[0].item() == pytest.approx(80.0) and s[-1].item() == pytest.approx(0.02)
    assert bool((s[1:] < s[:-1]).all())
    # rho = 7 spacing: (sigma_i)^(1/7) is linear in i.
    root = s ** (1 / 7)
    assert torch.allclose(root[1:] - root[:-1], (root[1] - root[0]).expand(79), atol=1e-4)


def test_edm_scalings(schedule):
    sigma = torch.tensor([0.02, 0.5, 80.0])
    c_skip, c_out = schedule.c_skip_out(sigma)
    assert torch.allclose(c_skip, 0.25 / (sigma**2 + 0.25))
    assert torch.allclose(schedule.c_in(sigma), 1 / (sigma**2 + 0.25).sqrt())
    assert torch.allclose(schedule.c_noise(sigma), 0.25 * sigma.log())
    assert torch.allclose(schedule.loss_weight(sigma), 1 / c_out**2)


def test_ctm_triplets_are_ordered_on_the_grid(schedule):
    t, u, s = schedule.sample_ctm_triplet(5000)
    grid = schedule.sigmas
    assert bool((t > u).all()) and bool((u >= s).all())
    index = {round(v, 5): i for i, v in enumerate(grid.tolist())}
    assert all(index[round(b, 5)] == index[round(a, 5)] + 1 for a, b in zip(t.tolist(), u.tolist()))
    assert s.min().item() == pytest.approx(0.02)  # s reaches sigma_min


def test_ctm_transition_boundary_conditions():
    x, g = torch.randn(4, 16, 2), torch.randn(4, 16, 2)
    t = torch.full((4,), 3.0)
    assert torch.equal(ctm_transition(x, g, t, t), x)
    assert torch.allclose(ctm_transition(x, g, t, torch.zeros(4)), g)


def test_student_output_at_sigma_min_equals_its_input():
    policy = make_policy(stage="distill")
    batch = make_batch(4)
    obs = policy._observation(batch)
    x = torch.randn(4, 16, 2)
    s_min = torch.full((4,), policy.config.sigma_min)
    g = policy.generator(x, s_min, s_min, obs, torch.zeros(4, 2))
    assert torch.allclose(ctm_transition(x, g, s_min, s_min), x)


def test_heun_step_is_exact_for_a_constant_denoiser():
    # With D(x, sigma) = x0 the ODE solution is x0 + (x_t - x0) * sigma / t: linear, so Heun is exact.
    x0, x_t = torch.randn(3, 16, 2), torch.randn(3, 16, 2) * 5
    t, u = torch.full((3,), 5.0), torch.full((3,), 1.5)
    x_u = heun_step(lambda x, sigma: x0.expand_as(x), x_t, t, u)
    assert torch.allclose(x_u, x0 + (x_t - x0) * 1.5 / 5.0, atol=1e-5)


def test_pseudo_huber_is_quadratic_near_zero_and_linear_far():
    c = 0.01
    small, large = torch.full((1, 4), 1e-4), torch.full((1, 4), 10.0)
    assert pseudo_huber(small, c).item() == pytest.approx((4 * 1e-8) / (2 * c), rel=1e-2)
    assert pseudo_huber(large, c).item() == pytest.approx(20.0 - c, rel=1e-4)
