"""Setting (d), scarce good demos: K of the 206 demos intact, every other one corrupted in place, its arms and grid.

Datasets (`datasets.RECIPES` scarce_*): `lerobot-contrastive-corrupt --keep_intact=K` of the clean demos, which K
drawn by the role's data seed, for K in `K_VALUES` and two kinds of corruption, OU noise (run names `d_k<K>_...`)
and held-bias noise (`d_bias_k<K>_...`), each with its consensus labels (`*_annotated`, the annotator's defaults).
Every arm trains teacher + one-step student at the profile's budget with the recipes of setting (c)
(`recipes.RECIPES`, the same flags and tuned values):

vanilla           all demos;
good_only         the consensus-good demos (the annotator's labels);
oracle_good_only  the truly intact demos (the dataset's meta/corruption.json): good-only without label errors;
clean_ceiling     all 206 demos before any corruption: one run per training seed (`d_clean_ceiling_s<seed>`),
                  the same for every K and kind;
ambient, binary, continuous, guided   the uses of the bad demos;
binary_balanced, ambient_balanced     binary and ambient with half of every training batch good frames
                                      (`--policy.contrastive.good_batch_fraction=0.5`);
ambient_two_thirds_good               ambient with two thirds of every batch good frames (f = 0.67);
ambient_mostly_good                   ambient with four fifths of every batch good frames (f = 0.8);
ambient_in_range_mostly_good          the same with every bad row's sigma drawn in [ambient_sigma_min, sigma_max]
                                      (`--policy.contrastive.ambient_sigmas=in_range`), none dropped;
ambient_adds_good_share               ambient with f = 0.5 + the dataset's good-labelled frame share p
                                      (`--policy.contrastive.good_batch_adds_good_share=true`);
ambient_from_<s>_adds_good_share      the same with ambient_sigma_min fixed at s (0.25; 1 and 2, setting (c)'s
                                      best) instead of the tuned value;
ambient_guided_w<w>_adds_good_share   the same with label conditioning: the bad demos train the good branch at
                                      sigma >= ambient_sigma_min and the bad branch below, where guidance of
                                      weight w (1, 3; 0 the control) pushes away from it
                                      (`--policy.contrastive.ambient_guidance`);
ambient_critic_adds_good_share        ambient_adds_good_share with a separate MLP critic (`contrast=critic`, its
                                      gradients stop in it) that scores contrastive decoding's N candidates;
vanilla_balanced                      the same batches, labels used for nothing else (the sampling alone);
ambient_contrast_balanced             ambient plus the generator's contrast against a frozen reference.

The report (`report_d`) reads, per K, the headroom H(K) = ceiling - good-only and each arm's share of it,
R = (arm - good-only) / H.
"""

from __future__ import annotations

from lerobot_contrastive_harness.experiments import recipes
from lerobot_contrastive_harness.experiments.datasets import SCARCE_K, scarce
from lerobot_contrastive_harness.experiments.protocol import Tuning
from lerobot_contrastive_harness.experiments.recipes import base_name, default_n  # noqa: F401  (this setting's API)
from lerobot_contrastive_harness.experiments.variants import Variant

K_VALUES = SCARCE_K
# Kind of corruption -> (run-name prefix, title); the first is the main one.
KINDS = {"ou": ("d_", "OU noise"), "bias": ("d_bias_", "held-bias noise")}
BASELINES = ("vanilla", "good_only", "oracle_good_only", "clean_ceiling")
METHODS = ("ambient", "binary", "continuous", "guided", "binary_balanced", "ambient_balanced", "vanilla_balanced",
           "ambient_contrast_balanced", "ambient_two_thirds_good", "ambient_mostly_good",
           "ambient_in_range_mostly_good", "ambient_adds_good_share",
           *(f"ambient_from_{s:g}_adds_good_share" for s in recipes.AMBIENT_SIGMA_MIN_CANDIDATES),
           *(f"ambient_guided_w{w:g}_adds_good_share" for w in recipes.AMBIENT_GUIDANCE_WEIGHTS),
           "ambient_critic_adds_good_share")
ARMS = (*BASELINES, *METHODS)
RECIPES = {arm: recipes.RECIPES[arm] for arm in ARMS}
CEILING = "clean_ceiling"
GOOD_ONLY = "good_only"
CONTRASTIVE = tuple(r for r in recipes.CONTRASTIVE if r in RECIPES)
CEILING_NAME = "d_clean_ceiling"


def prefix(kind: str, k: int) -> str:
    """Run-name prefix of the arms with `k` intact demos and `kind` corruption: `d_k20_`, `d_bias_k20_`."""
    if kind not in KINDS:
        raise ValueError(f"unknown kind of corruption {kind!r}; known: {list(KINDS)}")
    return f"{KINDS[kind][0]}k{k}_"


def dataset(kind: str, k: int, arm: str) -> str:
    """The dataset `arm` trains on: the clean demos (ceiling), the corrupted ones with their ground truth (oracle:
    its episodes are read from meta/corruption.json), else their consensus-labelled copy."""
    if arm == CEILING:
        return "clean"
    return scarce(kind, k) if arm == "oracle_good_only" else f"{scarce(kind, k)}_annotated"


def ceiling(t: Tuning, seed: int) -> Variant:
    """The clean-data ceiling of training seed `seed`: one run shared by every K and kind."""
    return recipes.variant(CEILING, f"{CEILING_NAME}_s{seed}", "d", t, seed, "clean", RECIPES)


def variant(kind: str, k: int, arm: str, t: Tuning, seed: int) -> Variant:
    """The Variant of `arm` with `k` intact demos, `kind` corruption and training seed `seed` (run
    `<prefix><arm>_s<seed>`; the ceiling: `d_clean_ceiling_s<seed>` whatever the K)."""
    if arm == CEILING:
        return ceiling(t, seed)
    return recipes.variant(arm, f"{prefix(kind, k)}{arm}_s{seed}", "d", t, seed, dataset(kind, k, arm), RECIPES)


def grid(t: Tuning, seeds: list[int], ks: tuple[int, ...] = K_VALUES,
         kinds: tuple[str, ...] = tuple(KINDS)) -> list[tuple[str, Variant]]:  # fmt: skip
    """(group, variant) of the setting-(d) grid in the runner's priority order: per training seed, the ceiling, then
    the baselines at every kind and K, then the methods at every kind and K. Groups: `ceiling`, `<kind>_k<K>`."""
    out = []
    for arms in (BASELINES, METHODS):
        for s in seeds:
            out += [("ceiling", ceiling(t, s))] if CEILING in arms else []
            out += [(f"{kind}_k{k}", variant(kind, k, a, t, s)) for kind in kinds for k in ks for a in arms
                    if a != CEILING]  # fmt: skip
    return out


def arm_of(base: str) -> tuple[str | None, int | None, str]:
    """(kind, K, arm) of a base run name (`d_bias_k20_guided`); the ceiling: (None, None, clean_ceiling)."""
    if base == CEILING_NAME:
        return None, None, CEILING
    kind = next(kind for kind, (p, _) in sorted(KINDS.items(), key=lambda x: -len(x[1][0])) if base.startswith(p))
    k_text, arm = base[len(KINDS[kind][0]) :].split("_", 1)
    return kind, int(k_text.removeprefix("k")), arm
