"""Setting (c), the paper's: the demos corrupted in place, its recipes, grids and claims.

Three datasets (`datasets.RECIPES` inplace_*): p = 0.3 OU (the headline), p = 0.5 OU, p = 0.3 held-bias. Each
recipe trains teacher + one-step student at the profile's budget (as settings (a) and (b)); the values a dev sweep
chooses (`protocol.TUNABLE`) enter its flags. Run names: `<grid prefix><recipe>_s<training seed>`.

Headline recipes (every training seed): vanilla, good-only, ambient, the guided student and the best contrastive
recipe; so does the clean-data ceiling (vanilla on the demos before their corruption), the reference that tells
whether filtering left anything for the bad demos to add. The other recipes of p = 0.3 OU, the LeRobot `diffusion`
peer and the held-bias / p = 0.5 grids (vanilla, good-only, ambient, best contrastive) train with the first
training seed only.
"""

from __future__ import annotations

from pathlib import Path

from lerobot_contrastive_harness.experiments.protocol import ROLES, TUNABLE, Tuning, tuning
from lerobot_contrastive_harness.experiments.variants import DECODING_N, PROFILES, Profile, Variant, variant_sheet
from lerobot_contrastive_harness.experiments.variants import command_sheet as variants_command_sheet

# Grid prefix -> (dataset, title).
GRIDS = {
    "c_": ("inplace_ou30_annotated", "p = 0.3, OU noise (headline)"),
    "c_bias_": ("inplace_bias30_annotated", "p = 0.3, held-bias noise"),
    "c_p50_": ("inplace_ou50_annotated", "p = 0.5, OU noise"),
}
_BINARY = ("--policy.contrastive.mode=binary",)
_NO_CONTRAST = (*_BINARY, "--policy.contrastive.contrast=none")


def _ambient(t: Tuning) -> tuple[str, ...]:
    return (*_NO_CONTRAST, "--policy.contrastive.label_conditioning=false",
            f"--policy.contrastive.ambient_sigma_min={t['ambient_sigma_min']}")  # fmt: skip


# Recipe -> (label, flags from the tuned values, good-only). Modes go through --policy.contrastive.mode here.
RECIPES = {
    "vanilla": ("vanilla BC (all demos)", lambda t: (), False),
    "good_only": ("BC on consensus-good demos", lambda t: (), True),
    "labels": ("label conditioning, no contrast", lambda t: _NO_CONTRAST, False),
    "ambient": ("ambient: bad demos only at sigma >= sigma_min", _ambient, False),
    "ambient_low": ("ambient + low-noise band",
                    lambda t: (*_ambient(t), f"--policy.contrastive.ambient_sigma_max_low={t['ambient_sigma_max_low']}"),
                    False),
    "binary": ("contrastive binary (batch negatives)", lambda t: _BINARY, False),
    "binary_noised": ("binary, same-state noised negatives",
                      lambda t: (*_BINARY, "--policy.contrastive.negatives=noised",
                                 f"--policy.contrastive.negative_noise_std={t['negative_noise_std']}"), False),
    "binary_neighbours": ("binary, same-state neighbour negatives",
                          lambda t: (*_BINARY, "--policy.contrastive.negatives=neighbours"), False),
    "guided": ("binary, guided student (amateur branch)",
               lambda t: (*_BINARY, f"--policy.contrastive.guidance_weight={t['guidance_weight']}"), False),
    "clean_ceiling": ("vanilla BC on the uncorrupted demos (ceiling)", lambda t: (), False),
}  # fmt: skip
# Recipes trained on another dataset than their grid's: the ceiling learns from the same 206 demos before the
# corruption, i.e. what any use of the bad demos could at best give back (no label, no noise).
RECIPE_DATA = {"clean_ceiling": "clean"}
CEILING = "clean_ceiling"
CONTRASTIVE = ("binary", "binary_noised", "binary_neighbours", "guided")
PEER_NAME = "c_diffusion"


def default_n(recipe: str) -> int:
    """The N a recipe's student is judged at: the policy's default N with a contrast, else 1."""
    return DECODING_N if recipe in CONTRASTIVE else 1


def variant(prefix: str, recipe: str, t: Tuning, seed: int, name: str | None = None) -> Variant:
    """The Variant of `recipe` on grid `prefix`'s dataset with training seed `seed` (run `<name>_s<seed>`)."""
    if recipe not in RECIPES:
        raise ValueError(f"unknown setting-(c) recipe {recipe!r}; known: {sorted(RECIPES)}")
    label, flags, good_only = RECIPES[recipe]
    decodings = (1, DECODING_N) if recipe in CONTRASTIVE else (1,)
    return Variant(f"{name or prefix + recipe}_s{seed}", "c", label, mode="binary" if flags(t) else "off",
                   good_only=good_only, decodings=decodings, flags=tuple(f for f in flags(t) if f not in _BINARY),
                   data=RECIPE_DATA.get(recipe, GRIDS[prefix][0]), seed=seed)  # fmt: skip


def peer(seed: int) -> Variant:
    return Variant(f"{PEER_NAME}_s{seed}", "c", "LeRobot diffusion (c_vanilla's wall clock)", decodings=(None,),
                   policy_type="diffusion", data=GRIDS["c_"][0], seed=seed)  # fmt: skip


def base_name(variant: Variant) -> str:
    """A run's name without its training-seed suffix."""
    return variant.name.rsplit("_s", 1)[0]


def headline(best: str) -> tuple[str, ...]:
    return tuple(dict.fromkeys(("vanilla", "good_only", "ambient", "guided", best)))


def grid(t: Tuning, seeds: list[int]) -> list[tuple[str, Variant]]:
    """(group, variant) of the whole setting-(c) grid in the runner's priority order: the headline at the first
    seed (vanilla first: the peer needs its wall time), the peer, the headline at the other seeds, the ceiling at
    every seed, the other recipes of p = 0.3 OU, then held-bias and p = 0.5."""
    best, first = t["best_recipe"], seeds[0]
    if best not in CONTRASTIVE:
        raise ValueError(f"best_recipe {best!r} is not a contrastive recipe of setting (c): {list(CONTRASTIVE)}")
    top = headline(best)
    out = [("headline", variant("c_", r, t, first)) for r in top] + [("peer", peer(first))]
    out += [("headline", variant("c_", r, t, s)) for s in seeds[1:] for r in top]
    out += [("ceiling", variant("c_", CEILING, t, s)) for s in seeds]
    out += [("other", variant("c_", r, t, first)) for r in RECIPES if r not in (*top, CEILING)]
    for prefix in ("c_bias_", "c_p50_"):
        out += [(prefix.strip("_"), variant(prefix, r, t, first)) for r in ("vanilla", "good_only", "ambient", best)]
    return out


def sweep_variants(key: str, values: list, t: Tuning, seeds: list[int]) -> list[tuple[object, Variant]]:
    """(candidate value, variant) of a dev sweep of tuned value `key`: the recipe that reads it, once per value and
    seed (best_recipe: each candidate recipe as in the grid)."""
    if key == "best_recipe":
        return [(r, variant("c_", r, t, s)) for r in values for s in seeds]
    recipe = TUNABLE[key][1]
    return [(v, variant("c_", recipe, Tuning({**t.values, key: v}, t.sources), s, f"c_{recipe}_{key}_{v}"))
            for v in values for s in seeds]  # fmt: skip


def command_sheet(profile: Profile, out: str) -> str:
    """Markdown: the commands of the setting-(c) test grid at training seed 1000 (`--train_seeds` repeats the
    headline recipes with other seeds) in the runner's layout `out`/test/, with the tuned values' defaults."""
    test, t = ROLES["test"], tuning("test", {}, Path("no-tuning-file"))
    lines = ["", "# Setting (c): the demos corrupted in place (`--setting c --role test`)", "",
             f"Role test: env seeds from {test.eval_seed}, data seed {test.data_seed}. The tuned values are shown at "
             f"their defaults ({', '.join(f'{k}={v}' for k, v in t.values.items())}); the grid reads the dev "
             "sweeps' choices from `<output_dir>/dev/tuning.json`. The peer's STEPS: c_vanilla's wall time.", ""]  # fmt: skip
    root = f"{out}/test"
    for _, v in grid(t, [1000]):
        lines += variant_sheet(v, profile, f"{root}/data", f"{root}/runs/{v.name}", f"{root}/evals", test.eval_seed)
    return "\n".join(lines)


def full_command_sheet(profile: Profile, out: str | None = None) -> str:
    """configs/pusht_<profile>.md: the commands of settings (b) and (a) and the ablations
    (`variants.command_sheet`), then setting (c)'s (`command_sheet`), in the runner's layout under `out` (default
    outputs/cmp_<profile>). Here and not in variants, which this module builds on: variants imports no setting."""
    out = out or f"outputs/cmp_{profile.name}"
    return variants_command_sheet(profile, out) + command_sheet(profile, out)


if __name__ == "__main__":
    import sys

    print(full_command_sheet(PROFILES[sys.argv[1]]))
