"""Contrastive decoding over N candidate action chunks: consensus (plausibility) filter, then contrastive pick.

Contrastive decoding for text keeps only tokens with p_expert >= alpha * max p_expert and then maximises
the expert-amateur contrast. A one-step generator has no tractable likelihood, so the plausibility of a
candidate is estimated by its consensus with the other samples: a Gaussian kernel density over pairwise
distances of the N chunks (bandwidth = median pairwise distance), a Monte-Carlo proxy of p_expert.
"""

import torch
from torch import Tensor


def consensus_density(candidates: Tensor) -> Tensor:
    """Leave-one-out kernel density of each candidate among the other N - 1 samples of its observation.

    candidates: (B, N, H, A) -> (B, N), in [0, 1]; all ones when N = 1 or all candidates coincide.
    """
    flat = candidates.flatten(2)
    b, n = flat.shape[:2]
    if n == 1:
        return torch.ones(b, n, device=flat.device)
    others = ~torch.eye(n, dtype=torch.bool, device=flat.device)
    dist = torch.cdist(flat, flat)[:, others].reshape(b, n, n - 1)  # distances to the other candidates
    bandwidth = dist.flatten(1).median(dim=1).values.clamp_min(1e-6).reshape(-1, 1, 1)
    return torch.exp(-0.5 * (dist / bandwidth) ** 2).mean(dim=2)


def plausible_mask(candidates: Tensor, alpha: float) -> tuple[Tensor, Tensor]:
    """Candidates whose consensus density is >= alpha * the best one's. Returns (mask (B, N) bool, density (B, N))."""
    density = consensus_density(candidates)
    return density >= alpha * density.max(dim=1, keepdim=True).values, density


def contrastive_pick(candidates: Tensor, scores: Tensor, alpha: float) -> tuple[Tensor, dict[str, Tensor]]:
    """Among plausible candidates, the one with the highest contrast score.

    candidates: (B, N, H, A); scores: (B, N), higher is better. Returns the chosen chunks (B, H, A) and a debug
    dict with `scores`, `density`, `plausible` (B, N) and `chosen` (B,) for inspection.
    """
    plausible, density = plausible_mask(candidates, alpha)
    chosen = scores.masked_fill(~plausible, float("-inf")).argmax(dim=1)
    picked = candidates[torch.arange(candidates.shape[0], device=candidates.device), chosen]
    return picked, {"scores": scores, "density": density, "plausible": plausible, "chosen": chosen}


def standardise(scores: Tensor) -> Tensor:
    """Zero-mean, unit-std scores over the candidates of each observation; (B, N) -> (B, N)."""
    return (scores - scores.mean(dim=1, keepdim=True)) / scores.std(dim=1, keepdim=True).clamp_min(1e-6)
