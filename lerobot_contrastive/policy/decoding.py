"""Contrastive decoding over N candidate action chunks: consensus (plausibility) filter, then contrastive pick.

Contrastive decoding for text keeps only tokens with p_expert >= alpha * max p_expert and then maximises
the expert-amateur contrast. A one-step generator has no tractable likelihood, so the plausibility of a
candidate is estimated by its consensus with the other samples: a Gaussian kernel density over its distances to the
other chunks (bandwidth = the median pairwise distance among those others), a Monte-Carlo proxy of p_expert.
"""

import torch
from torch import Tensor


def consensus_density(candidates: Tensor) -> Tensor:
    """Leave-one-out kernel density of each candidate among the other N - 1 samples of its observation.

    The bandwidth of candidate i is the median pairwise distance among the OTHER candidates, so an outlier cannot
    widen its own kernel (a bandwidth that includes its own distances lets it pass the filter). With N = 2 there is
    no such distance (two candidates cannot outvote each other): all ones, as for N = 1 or coinciding candidates.
    candidates: (B, N, H, A) -> (B, N), in [0, 1].
    """
    flat = candidates.flatten(2)
    b, n = flat.shape[:2]
    if n <= 2:
        return torch.ones(b, n, device=flat.device)
    dist = torch.cdist(flat, flat)
    others = ~torch.eye(n, dtype=torch.bool, device=flat.device)
    rows, cols = torch.triu_indices(n, n, offset=1, device=flat.device)  # the P = N (N - 1) / 2 pairs
    pairs = dist[:, rows, cols]  # (B, P)
    # (N, P') the pairs that involve neither j nor k = i, P' = (N - 1) (N - 2) / 2
    without = torch.stack([torch.nonzero((rows != i) & (cols != i)).reshape(-1) for i in range(n)])
    bandwidth = pairs[:, without].median(dim=2).values.clamp_min(1e-6)  # (B, N)
    to_others = dist[:, others].reshape(b, n, n - 1)
    return torch.exp(-0.5 * (to_others / bandwidth.unsqueeze(-1)) ** 2).mean(dim=2)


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
