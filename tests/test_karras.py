"""Noise schedule, EDM scalings, CTM boundary condition and the Heun teacher step."""

import pytest
import torch

from lerobot_contrastive.policy.karras import KarrasSchedule, ctm_transition, heun_solve, heun_step, pseudo_huber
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


def _grid_index(schedule: KarrasSchedule, sigmas: torch.Tensor) -> torch.Tensor:
    return (sigmas.unsqueeze(1) - schedule.sigmas.unsqueeze(0)).abs().argmin(dim=1)


def test_ctm_triplets_are_ordered_on_the_grid(schedule):
    t, u, s = (_grid_index(schedule, v) for v in schedule.sample_ctm_triplet(5000, "neighbour"))
    assert bool((t < u).all()) and bool((u <= s).all())  # indices grow as sigma falls: t > u >= s
    assert torch.equal(u, t + 1)  # neighbour: one teacher step
    assert s.max().item() == len(schedule.sigmas) - 1  # s reaches sigma_min


def test_uniform_ctm_jump_lands_anywhere_between_s_and_t(schedule):
    t, u, s = (_grid_index(schedule, v) for v in schedule.sample_ctm_triplet(20000, "uniform"))
    assert bool((t < u).all()) and bool((u <= s).all())
    jump = u - t
    assert jump.max().item() > 40  # long teacher solves occur ...
    assert (u == s).any() and (jump == 1).any()  # ... as do u = s (pure teacher target) and one-bin steps
    # Given t and s, u is uniform on [t + 1, s]: its mean position is the middle of that span.
    middle = (u - t - 1).float() / (s - t - 1).clamp_min(1).float()
    assert middle[s - t > 10].mean().item() == pytest.approx(0.5, abs=0.02)
    with pytest.raises(ValueError, match="CTM jump"):
        schedule.sample_ctm_triplet(4, "far")


def test_ctm_transition_boundary_conditions():
    x, g = torch.randn(4, 16, 2), torch.randn(4, 16, 2)
    t = torch.full((4,), 3.0)
    assert torch.equal(ctm_transition(x, g, t, t), x)
    assert torch.allclose(ctm_transition(x, g, t, torch.zeros(4)), g)


def test_student_output_at_sigma_min_equals_its_input():
    policy = make_policy(stage="distill")
    batch = make_batch(4)
    obs = policy.model.observation(batch)
    x = torch.randn(4, 16, 2)
    s_min = torch.full((4,), policy.config.sigma_min)
    g = policy.model.generator(x, s_min, s_min, obs, torch.zeros(4, 2))
    assert torch.allclose(ctm_transition(x, g, s_min, s_min), x)


def test_heun_step_is_exact_for_a_constant_denoiser():
    # With D(x, sigma) = x0 the ODE solution is x0 + (x_t - x0) * sigma / t: linear, so Heun is exact.
    x0, x_t = torch.randn(3, 16, 2), torch.randn(3, 16, 2) * 5
    t, u = torch.full((3,), 5.0), torch.full((3,), 1.5)
    x_u = heun_step(lambda x, sigma: x0.expand_as(x), x_t, t, u)
    assert torch.allclose(x_u, x0 + (x_t - x0) * 1.5 / 5.0, atol=1e-5)


def test_heun_solve_converges_to_the_exact_ode_solution_of_gaussian_data():
    # x0 ~ N(0, sd^2): the ideal denoiser is D = sd^2 / (sigma^2 + sd^2) x and the probability-flow ODE
    # solution is x(u) = x(t) sqrt(u^2 + sd^2) / sqrt(t^2 + sd^2); Heun is not exact here, so more steps help.
    sd = 0.5
    x_t = torch.randn(3, 16, 2) * 20
    t, u = torch.tensor([80.0, 10.0, 2.0]), torch.tensor([0.02, 0.5, 1.0])

    def denoiser(x, sigma):
        return sd**2 / (sigma**2 + sd**2).reshape(-1, 1, 1) * x

    exact = x_t * ((u**2 + sd**2) / (t**2 + sd**2)).sqrt().reshape(-1, 1, 1)
    errors = {n: (heun_solve(denoiser, x_t, t, u, n, rho=7.0) - exact).abs().max().item() for n in (1, 2, 8)}
    assert errors[8] < errors[2] < errors[1]
    assert errors[8] < 1e-2 * exact.abs().max().item()
    assert torch.equal(heun_solve(denoiser, x_t, t, u, 1, rho=7.0), heun_step(denoiser, x_t, t, u))


def test_pseudo_huber_is_quadratic_near_zero_and_linear_far():
    c = 0.01
    small, large = torch.full((1, 4), 1e-4), torch.full((1, 4), 10.0)
    assert pseudo_huber(small, c).item() == pytest.approx((4 * 1e-8) / (2 * c), rel=1e-2)
    assert pseudo_huber(large, c).item() == pytest.approx(20.0 - c, rel=1e-4)
