"""The training recipes the role-based settings share ((c): the demos corrupted in place; (d): scarce good demos).

A recipe is a label, the --policy.* flags it adds from the tuned values (`protocol.TUNABLE`) and the episodes it
trains on: all of them, the consensus-good ones (good-only) or the truly intact ones (the oracle of good-only,
read from the dataset's meta/corruption.json). `variant` turns a recipe into the grid's `Variant`; each setting
picks the recipes it runs (`setting_c.RECIPES`, `setting_d.RECIPES`) and the dataset each trains on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from lerobot_contrastive_harness.experiments.protocol import Tuning
from lerobot_contrastive_harness.experiments.variants import DECODING_N, Variant

_MODE = "--policy.contrastive.mode="
_BINARY = (f"{_MODE}binary",)
_NO_CONTRAST = (*_BINARY, "--policy.contrastive.contrast=none")
EPISODES = ("all", "good", "intact")


def _good_frames(fraction: float) -> str:
    """Good-frame batches (policy/good_frames.py): `fraction` of every training batch drawn from the good frames."""
    return f"--policy.contrastive.good_batch_fraction={fraction}"


_BALANCED = _good_frames(0.5)
# Fixed ambient_sigma_min values of setting (d)'s ambient_from_<s>_adds_good_share arms, beside the tuned value
# (0.5): 1 and 2 are the best of setting (c)'s dev sweep (benchmarks/results/sweep_ambient_sigma_min.json), 0.25
# the next value below 0.5.
AMBIENT_SIGMA_MIN_CANDIDATES = (0.25, 1.0, 2.0)


def _ambient_from(sigma_min: float, contrast: str = "none") -> tuple[str, ...]:
    """Ambient use of the bad demos: they train the denoiser only at noise levels sigma >= `sigma_min`; `contrast`:
    none, or critic (a separate MLP whose gradients stop in it, for contrastive decoding)."""
    return (*_BINARY, f"--policy.contrastive.contrast={contrast}", "--policy.contrastive.label_conditioning=false",
            f"--policy.contrastive.ambient_sigma_min={sigma_min}")  # fmt: skip


def _ambient(t: Tuning) -> tuple[str, ...]:
    return _ambient_from(t["ambient_sigma_min"])


# Good-frame batches of f = 0.5 plus the training dataset's good share.
_ADDS_GOOD_SHARE = (_BALANCED, "--policy.contrastive.good_batch_adds_good_share=true")


def _ambient_adds_good_share(sigma_min: float, contrast: str = "none") -> tuple[str, ...]:
    return (*_ambient_from(sigma_min, contrast), *_ADDS_GOOD_SHARE)


# Guidance weights of setting (d)'s ambient_guided_w<w>_adds_good_share arms (guidance below ambient_sigma_min only;
# w = 0: the label-conditioned network and its bad branch without guidance, the control).
AMBIENT_GUIDANCE_WEIGHTS = (0.0, 1.0, 3.0)


def _ambient_guided_adds_good_share(t: Tuning, weight: float) -> tuple[str, ...]:
    """Ambient with guidance: the bad demos train the good branch at sigma >= sigma_min and the bad branch below,
    where guidance with `weight` pushes away from it; no label dropout, so the good branch keeps every good row."""
    return (*_NO_CONTRAST, "--policy.contrastive.label_dropout=0",
            f"--policy.contrastive.ambient_sigma_min={t['ambient_sigma_min']}",
            "--policy.contrastive.ambient_guidance=true", f"--policy.contrastive.guidance_weight={weight}",
            *_ADDS_GOOD_SHARE)  # fmt: skip


@dataclass(frozen=True)
class Recipe:
    """`flags(tuning)`: the recipe's flags (a `--policy.contrastive.mode=` flag among them sets the Variant's mode);
    `episodes`: "all", "good" (consensus-good: good-only) or "intact" (the ground truth: oracle good-only)."""

    label: str
    flags: Callable[[Tuning], tuple[str, ...]]
    episodes: str = "all"

    def __post_init__(self) -> None:
        if self.episodes not in EPISODES:
            raise ValueError(f"episodes must be one of {EPISODES}, got {self.episodes!r}")


RECIPES = {
    "vanilla": Recipe("vanilla BC (all demos)", lambda t: ()),
    "good_only": Recipe("BC on consensus-good demos", lambda t: (), "good"),
    "oracle_good_only": Recipe("BC on the truly intact demos (oracle labels)", lambda t: (), "intact"),
    "labels": Recipe("label conditioning, no contrast", lambda t: _NO_CONTRAST),
    "ambient": Recipe("ambient: bad demos only at sigma >= sigma_min", _ambient),
    "ambient_low": Recipe("ambient + low-noise band", lambda t: (
        *_ambient(t), f"--policy.contrastive.ambient_sigma_max_low={t['ambient_sigma_max_low']}")),
    "binary": Recipe("contrastive binary (batch negatives)", lambda t: _BINARY),
    "continuous": Recipe("contrastive continuous scores (batch negatives)", lambda t: (f"{_MODE}continuous",)),
    "binary_noised": Recipe("binary, same-state noised negatives", lambda t: (
        *_BINARY, "--policy.contrastive.negatives=noised",
        f"--policy.contrastive.negative_noise_std={t['negative_noise_std']}")),
    "binary_neighbours": Recipe("binary, same-state neighbour negatives",
                                lambda t: (*_BINARY, "--policy.contrastive.negatives=neighbours")),
    "guided": Recipe("binary, guided student (amateur branch)",
                     lambda t: (*_BINARY, f"--policy.contrastive.guidance_weight={t['guidance_weight']}")),
    "vanilla_balanced": Recipe("vanilla, half of each batch good frames (labels pick frames only)", lambda t: (
        *_NO_CONTRAST, "--policy.contrastive.label_conditioning=false", _BALANCED)),
    "ambient_contrast_balanced": Recipe("ambient + contrast (frozen reference), half of each batch good frames",
                                        lambda t: (*_BINARY, "--policy.contrastive.label_conditioning=false",
                                                   f"--policy.contrastive.ambient_sigma_min={t['ambient_sigma_min']}",
                                                   _BALANCED)),
    "binary_balanced": Recipe("binary, half of each batch good frames", lambda t: (*_BINARY, _BALANCED)),
    "ambient_balanced": Recipe("ambient, half of each batch good frames", lambda t: (*_ambient(t), _BALANCED)),
    "ambient_two_thirds_good": Recipe("ambient, two thirds of each batch good frames",
                                      lambda t: (*_ambient(t), _good_frames(0.67))),
    "ambient_mostly_good": Recipe("ambient, four fifths of each batch good frames",
                                  lambda t: (*_ambient(t), _good_frames(0.8))),
    "ambient_in_range_mostly_good": Recipe(
        "ambient, every bad row's sigma drawn in its range, four fifths of each batch good frames",
        lambda t: (*_ambient(t), "--policy.contrastive.ambient_sigmas=in_range", _good_frames(0.8))),
    "ambient_adds_good_share": Recipe("ambient, half of each batch good frames plus the dataset's good share",
                                      lambda t: _ambient_adds_good_share(t["ambient_sigma_min"])),
    **{f"ambient_from_{s:g}_adds_good_share": Recipe(
        f"ambient from sigma {s:g}, half of each batch good frames plus the dataset's good share",
        lambda t, s=s: _ambient_adds_good_share(s)) for s in AMBIENT_SIGMA_MIN_CANDIDATES},
    "ambient_critic_adds_good_share": Recipe(
        "ambient, f = 0.5 + the good share, a separate MLP critic (contrast=critic) picks among N chunks",
        lambda t: _ambient_adds_good_share(t["ambient_sigma_min"], "critic")),
    **{f"ambient_guided_w{w:g}_adds_good_share": Recipe(
        f"ambient + guidance (w = {w:g}) below sigma_min, half of each batch good frames plus the dataset's good share",
        lambda t, w=w: _ambient_guided_adds_good_share(t, w)) for w in AMBIENT_GUIDANCE_WEIGHTS},
    "clean_ceiling": Recipe("vanilla BC on the uncorrupted demos (ceiling)", lambda t: ()),
}  # fmt: skip
# Recipes with a contrast: their students are also evaluated with contrastive decoding at the default N.
CONTRASTIVE = ("binary", "binary_noised", "binary_neighbours", "guided", "continuous", "binary_balanced",
               "ambient_contrast_balanced", "ambient_critic_adds_good_share")


def decodings(recipe: str) -> tuple[int, ...]:
    """The N values a recipe's student is evaluated at: 1, and the policy's default N with a contrast."""
    return (1, DECODING_N) if recipe in CONTRASTIVE else (1,)


def default_n(recipe: str) -> int:
    """The N a recipe's student is judged at: the policy's default N with a contrast, else 1."""
    return DECODING_N if recipe in CONTRASTIVE else 1


def variant(recipe: str, name: str, setting: str, t: Tuning, seed: int, data: str,
            known: dict[str, Recipe] = RECIPES) -> Variant:  # fmt: skip
    """The Variant `name` of `recipe` (one of `known`, a setting's table) on dataset `data` with training seed
    `seed`: its mode from its mode flag (else off), the other flags as they are."""
    if recipe not in known:
        raise ValueError(f"unknown setting-({setting}) recipe {recipe!r}; known: {sorted(known)}")
    r = known[recipe]
    flags = r.flags(t)
    modes = [f.removeprefix(_MODE) for f in flags if f.startswith(_MODE)]
    return Variant(name, setting, r.label, mode=modes[-1] if modes else "off", good_only=r.episodes == "good",
                   decodings=decodings(recipe),
                   flags=tuple(f for f in flags if not f.startswith(_MODE)), data=data, seed=seed,
                   intact_only=r.episodes == "intact")  # fmt: skip


def base_name(variant: Variant) -> str:
    """A run's name without its training-seed suffix."""
    return variant.name.rsplit("_s", 1)[0]
