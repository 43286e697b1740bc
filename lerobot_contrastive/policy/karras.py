"""Karras / EDM noise-level math for the teacher (EDM) and the student (CTM): pure functions of sigma.

The sigma grid and the EDM preconditioning (c_in, c_skip, c_out, c_noise) come from diffusers'
`EDMEulerScheduler`; what diffusers does not have is written here: the CTM student map
G(x_t, t, s) = (s / t) x_t + (1 - s / t) g(x_t, t, s) (Kim et al., 2024), the Heun step between two
arbitrary noise levels used as the distillation teacher, and the log-normal training sigmas.
"""

import math
from collections.abc import Callable

import torch
from diffusers import EDMEulerScheduler
from torch import Tensor

# Where the CTM target's intermediate time u lies between t and s (`sample_ctm_triplet`; the config's `ctm_jump`).
CTM_JUMPS = ("neighbour", "uniform")

Denoiser = Callable[[Tensor, Tensor], Tensor]
"""D(x_sigma, sigma) -> estimate of x_0; x: (B, ...), sigma: (B,)."""


def _expand(sigma: Tensor, like: Tensor) -> Tensor:
    """(B,) -> (B, 1, ..., 1) broadcastable against `like`."""
    return sigma.reshape(-1, *([1] * (like.ndim - 1)))


class KarrasSchedule:
    """Discretised Karras sigmas (descending, sigma_max ... sigma_min) and EDM scalings."""

    def __init__(self, sigma_min: float, sigma_max: float, sigma_data: float, rho: float, num_bins: int):
        if num_bins < 2:
            raise ValueError(f"num_bins must be >= 2, got {num_bins}")
        self._edm = EDMEulerScheduler(
            sigma_min=sigma_min,
            sigma_max=sigma_max,
            sigma_data=sigma_data,
            rho=rho,
            num_train_timesteps=num_bins - 1,
            final_sigmas_type="sigma_min",
        )
        # diffusers appends a final sigma to the num_train_timesteps + 1 ramp values; drop it.
        self.sigmas = self._edm.sigmas[:num_bins].to(torch.float32)
        self.sigma_min, self.sigma_max, self.sigma_data, self.rho = sigma_min, sigma_max, sigma_data, rho

    def c_in(self, sigma: Tensor) -> Tensor:
        return self._edm.precondition_inputs(torch.ones_like(sigma), sigma)

    def c_noise(self, sigma: Tensor) -> Tensor:
        """0.25 * log(sigma), the network's time input."""
        return self._edm.precondition_noise(sigma)

    def c_skip_out(self, sigma: Tensor) -> tuple[Tensor, Tensor]:
        """EDM skip and output scalings, so that D = c_skip x + c_out F."""
        sd2 = self.sigma_data**2
        c_skip = sd2 / (sigma**2 + sd2)
        c_out = sigma * self.sigma_data / (sigma**2 + sd2).sqrt()
        return c_skip, c_out

    def loss_weight(self, sigma: Tensor) -> Tensor:
        """Karras loss weight lambda(sigma) = (sigma^2 + sigma_data^2) / (sigma sigma_data)^2 = 1 / c_out^2."""
        return (sigma**2 + self.sigma_data**2) / (sigma * self.sigma_data) ** 2

    def sample_training_sigmas(self, n: int, p_mean: float, p_std: float, device=None) -> Tensor:
        """Log-normal sigmas (EDM's training distribution), clamped to [sigma_min, sigma_max]; (n,)."""
        sigma = (torch.randn(n, device=device) * p_std + p_mean).exp()
        return sigma.clamp(self.sigma_min, self.sigma_max)

    def sample_sigmas_in(self, n: int, p_mean: float, p_std: float, low: float, high: float, device=None) -> Tensor:
        """Log-normal sigmas restricted to [low, high] by inverse-CDF sampling, so no draw piles up at a bound; (n,)."""
        cdf = torch.special.ndtr(torch.tensor([math.log(low) - p_mean, math.log(high) - p_mean]) / p_std)
        u = cdf[0] + (cdf[1] - cdf[0]) * torch.rand(n, device=device)
        return (p_mean + p_std * torch.special.ndtri(u)).exp().clamp(low, high)

    def sample_ctm_triplet(self, n: int, jump: str, device=None) -> tuple[Tensor, Tensor, Tensor]:
        """CTM times t > u >= s on the grid; three (n,) tensors of sigmas. s is uniform on the grid below t.

        jump="neighbour": u is t's neighbour (one teacher step, Consistency Policy's choice);
        jump="uniform": u is uniform on the grid in [s, t) (Kim et al. 2024), so the teacher ODE is solved
        over up to the whole span and u = s makes the target the teacher's solution itself.
        """
        if jump not in CTM_JUMPS:
            raise ValueError(f"CTM jump must be one of {CTM_JUMPS}, got {jump!r}")
        last = len(self.sigmas) - 1
        t_idx = torch.randint(0, last, (n,), device=device)
        s_idx = _uniform_int(t_idx + 1, last, device)
        u_idx = t_idx + 1 if jump == "neighbour" else _uniform_int(t_idx + 1, s_idx, device)
        sig = self.sigmas.to(device)
        return sig[t_idx], sig[u_idx], sig[s_idx]

    def inference_sigmas(self, steps: int) -> Tensor:
        """steps + 1 sigmas from sigma_max to sigma_min, evenly spaced on the grid."""
        idx = torch.linspace(0, len(self.sigmas) - 1, steps + 1).round().long()
        return self.sigmas[idx]


def _uniform_int(low: Tensor, high: Tensor | int, device=None) -> Tensor:
    """One integer uniform in [low_i, high_i] (inclusive) per element of `low`."""
    span = (high - low + 1).to(torch.float32)
    return low + (torch.rand(low.shape, device=device) * span).long().clamp(max=span.long() - 1)


def ctm_transition(x_t: Tensor, g: Tensor, t: Tensor, s: Tensor) -> Tensor:
    """CTM student map G(x_t, t, s) = (s/t) x_t + (1 - s/t) g, g = g_theta(x_t, t, s) (an x_0 estimate).

    G(x, t, t) = x for any g (the boundary condition); G(x, t, 0) = g.
    """
    ratio = _expand(s / t, x_t)
    return ratio * x_t + (1 - ratio) * g


def heun_step(denoiser: Denoiser, x_t: Tensor, t: Tensor, u: Tensor) -> Tensor:
    """One Heun (2nd-order) step of the probability-flow ODE dx/dsigma = (x - D(x, sigma)) / sigma from t to u > 0."""
    d_t = (x_t - denoiser(x_t, t)) / _expand(t, x_t)
    x_euler = x_t + _expand(u - t, x_t) * d_t
    d_u = (x_euler - denoiser(x_euler, u)) / _expand(u, x_t)
    return x_t + _expand(u - t, x_t) * (d_t + d_u) / 2


def heun_solve(denoiser: Denoiser, x_t: Tensor, t: Tensor, u: Tensor, steps: int, rho: float) -> Tensor:
    """`steps` Heun steps from t to u (per-sample sigmas, (B,)), spaced evenly in sigma^(1/rho) as the Karras grid."""
    ramp_t, ramp_u = t ** (1 / rho), u ** (1 / rho)
    levels = [t, *((ramp_t + i / steps * (ramp_u - ramp_t)) ** rho for i in range(1, steps)), u]
    for start, end in zip(levels[:-1], levels[1:], strict=True):
        x_t = heun_step(denoiser, x_t, start, end)
    return x_t


def pseudo_huber(residual: Tensor, c: float) -> Tensor:
    """sqrt(||r||^2 + c^2) - c per sample, ||.|| over all non-batch dims; (B, ...) -> (B,)."""
    sq = residual.flatten(1).pow(2).sum(dim=1)
    return (sq + c**2).sqrt() - c
