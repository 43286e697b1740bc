"""Loss terms: EDM denoising (DSM), consistency trajectory matching (CTM), the contrastive losses and the
generator's bounded implicit reward that they train.

Every loss returns one value per sample, (B,), so callers can mask, weight by quality and average.
"""

from collections.abc import Callable

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from lerobot_contrastive.policy.karras import KarrasSchedule, ctm_transition, heun_solve, pseudo_huber

XPredictor = Callable[[Tensor, Tensor, Tensor], Tensor]
"""g(x_t, t, s) -> x_0 estimate; x_t: (B, H, A), t, s: (B,)."""


def noised(x0: Tensor, sigma: Tensor) -> Tensor:
    """x0 + sigma * epsilon, epsilon ~ N(0, I): x0 (B, H, A), sigma (B,)."""
    return x0 + sigma.reshape(-1, 1, 1) * torch.randn_like(x0)


def dsm_loss(prediction: Tensor, x0: Tensor, sigma: Tensor, huber_c: float, schedule: KarrasSchedule) -> Tensor:
    """EDM denoising loss with Karras weights: pseudo-Huber of sqrt(lambda(sigma)) (g(x_sigma, sigma, sigma) - x0).

    prediction: g(x_sigma, sigma, sigma) (B, H, A) at x_sigma = `noised(x0, sigma)`; x0: (B, H, A) clean normalised
    chunks; sigma: (B,). Scaling the residual by sqrt(lambda) = 1 / c_out makes this the pseudo-Huber distance of the
    network output to its effective target, as in EDM. Returns (B,).
    """
    residual = (prediction - x0) * schedule.loss_weight(sigma).sqrt().reshape(-1, 1, 1)
    return pseudo_huber(residual, huber_c)


def ctm_loss(
    jump: Tensor,
    x_t: Tensor,
    target: XPredictor,
    teacher: Callable[[Tensor, Tensor], Tensor],
    times: tuple[Tensor, Tensor, Tensor],
    schedule: KarrasSchedule,
    huber_c: float,
    teacher_steps: int,
) -> Tensor:
    """Consistency trajectory matching (Kim et al. 2024; Consistency Policy's distillation). Returns (B,).

    With times t > u >= s (B,) each on the Karras grid (`KarrasSchedule.sample_ctm_triplet`) and x_t = `noised(x0,
    t)`: `jump` is the student's g_theta(x_t, t, s) (B, H, A), with gradients (the caller makes that pass, batched
    with the DSM pass of the same network); the target first solves the teacher ODE t -> u with `teacher_steps` Heun
    steps, then jumps with the EMA network G_ema(x_u, u, s). Both are mapped to sigma_min with the EMA network and
    compared. Gradients flow through the student jump AND through the EMA network's map of it (its parameters are
    frozen, its input is not): the public Consistency Policy code ran this whole computation under no_grad until
    July 2024, which silently made the CTM term a no-op.
    """
    t, u, s = times
    s_min = torch.full_like(s, schedule.sigma_min)
    x_s_student = ctm_transition(x_t, jump, t, s)
    prediction = ctm_transition(x_s_student, target(x_s_student, s, s_min), s, s_min)
    with torch.no_grad():
        x_u = heun_solve(teacher, x_t, t, u, teacher_steps, schedule.rho)
        x_s_target = ctm_transition(x_u, target(x_u, u, s), u, s)
        reference = ctm_transition(x_s_target, target(x_s_target, s, s_min), s, s_min)
    return pseudo_huber(prediction - reference, huber_c)


def weighted_sq_error(prediction: Tensor, x0: Tensor, sigma: Tensor, schedule: KarrasSchedule) -> Tensor:
    """Mean squared error of an x_0 estimate, Karras-weighted: lambda(sigma) * mean((prediction - x0)^2).

    prediction, x0: (B, ...); sigma: (B,). lambda = 1 / c_out^2 makes it the error of the network's raw output
    against its effective target, O(1) for an untrained network at every sigma. Returns (B,).
    """
    return schedule.loss_weight(sigma) * (prediction - x0).flatten(1).pow(2).mean(dim=1)


def implicit_reward(error: Tensor, reference_error: Tensor, beta: float, bound: float) -> Tensor:
    """Bounded implicit reward f = bound * tanh(beta * (reference_error - error) / bound), any shape.

    Diffusion-DPO: beta * (e_ref - e) is a proxy of log p_theta(a|s) - log p_ref(a|s). The tanh keeps |f| < bound:
    once a chunk is pushed ~bound / beta beyond the reference, its gradient vanishes.
    """
    return bound * torch.tanh(beta * (reference_error - error) / bound)


def quality_contrastive_loss(logits: Tensor, quality: Tensor, positive: Tensor | None = None) -> Tensor:
    """Binary / continuous contrastive loss of paper eq. 3.5; logits[i, j] = f(s_i, a_j), positive a_i at
    column positive[i] (default: j = i, the batch's own chunks as candidates).

    loss_i = -[q_i log softmax(f(s_i, .))_i + (1 - q_i) log softmax(-f~_i)_i], f~_i = f(s_i, .) with its gradient
    stopped at every candidate but a_i. q = 1 (good) pulls f(s_i, a_i) above the other candidates and pushes them
    down; q = 0 (bad) pushes f(s_i, a_i) below them and leaves them where they are: without the stop, the push's
    gradient -softmax(-f(s_i, .))_j would raise f of the other candidates (other states' chunks, or sampled ones)
    under s_i, most of the contrast's gradient when most samples are bad. The value is eq. 3.5's; continuous q
    weights both terms. logits: (B, M); quality: (B,) in [0, 1]; positive: (B,) long. Returns (B,).
    """
    if positive is None:
        positive = torch.arange(logits.shape[0], device=logits.device)
    own = torch.zeros_like(logits, dtype=torch.bool).scatter_(1, positive[:, None], True)
    pull = F.cross_entropy(logits, positive, reduction="none")
    push = F.cross_entropy(-torch.where(own, logits, logits.detach()), positive, reduction="none")
    return quality * pull + (1 - quality) * push


def same_state_contrastive_loss(logits: Tensor, quality: Tensor) -> Tensor:
    """The contrastive loss with same-state negatives, all of them bad: logits (B, M) = f(s_i, .) of the own chunk
    (column 0) and M - 1 negatives of the same state; quality (B,) in [0, 1]. Returns (B,).

    loss_i = q_i (-log softmax(f_i)_0) + (1 - q_i) (-log sigmoid(-f_i0)): a good own chunk is pulled above its
    (bad) negatives, which are pushed down; a bad own chunk is pushed below the reference (f = 0) alone, so no
    chunk but a good own one is ever pulled up.
    """
    pull = F.cross_entropy(logits, torch.zeros_like(quality, dtype=torch.long), reduction="none")
    push = F.softplus(logits[:, 0])
    return quality * pull + (1 - quality) * push
