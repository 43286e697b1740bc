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

from lerobot_contrastive_harness.experiments import recipes
from lerobot_contrastive_harness.experiments.protocol import ROLES, TUNABLE, Tuning, tuning
from lerobot_contrastive_harness.experiments.recipes import base_name, default_n  # noqa: F401  (this setting's API)
from lerobot_contrastive_harness.experiments.variants import PROFILES, Profile, Variant, variant_sheet
from lerobot_contrastive_harness.experiments.variants import command_sheet as variants_command_sheet

# Grid prefix -> (dataset, title).
GRIDS = {
    "c_": ("inplace_ou30_annotated", "p = 0.3, OU noise (headline)"),
    "c_bias_": ("inplace_bias30_annotated", "p = 0.3, held-bias noise"),
    "c_p50_": ("inplace_ou50_annotated", "p = 0.5, OU noise"),
}
# The recipes of setting (c) (`recipes.RECIPES`: label, flags from the tuned values, episodes), in grid order.
RECIPES = {name: recipes.RECIPES[name] for name in (
    "vanilla", "good_only", "labels", "ambient", "ambient_low", "binary", "binary_noised", "binary_neighbours",
    "guided", "ambient_adds_good_share", "ambient_critic_adds_good_share", "clean_ceiling")}  # fmt: skip
# Recipes trained on another dataset than their grid's: the ceiling learns from the same 206 demos before the
# corruption, i.e. what any use of the bad demos could at best give back (no label, no noise).
RECIPE_DATA = {"clean_ceiling": "clean"}
CEILING = "clean_ceiling"
CONTRASTIVE = tuple(r for r in recipes.CONTRASTIVE if r in RECIPES)
PEER_NAME = "c_diffusion"


def variant(prefix: str, recipe: str, t: Tuning, seed: int, name: str | None = None) -> Variant:
    """The Variant of `recipe` on grid `prefix`'s dataset with training seed `seed` (run `<name>_s<seed>`)."""
    return recipes.variant(recipe, f"{name or prefix + recipe}_s{seed}", "c", t, seed,
                           RECIPE_DATA.get(recipe, GRIDS[prefix][0]), RECIPES)  # fmt: skip


def peer(seed: int) -> Variant:
    return Variant(f"{PEER_NAME}_s{seed}", "c", "LeRobot diffusion (c_vanilla's wall clock)", decodings=(None,),
                   policy_type="diffusion", data=GRIDS["c_"][0], seed=seed)  # fmt: skip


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
