"""The protocol of setting (c): which seeds choose values (dev) and which report them (test), and the tuned values.

Every evaluation and dataset has a role. `dev`: env seeds 200000.. and data seed 1 (the corruption and, for
simulated sources, the source episodes), on which every value is chosen; `test`: env seeds 300000.. and data
seed 7, never used for a choice. Seeds already used for a choice elsewhere are refused for test: data seed 0 (the
label thresholds were tuned on it), env seeds 100000..100099 (benchmarks/teacher_pilot.sh chose generator_weight
and max_sigma there) and 1000..1049 (benchmarks/student_recipe.sh chose ema_decay there).

The tuned values (`TUNABLE`) are chosen on dev by a sweep (`select`: the candidate whose one-step student at its
default N has the highest dev avg_max_reward, mean over the sweep's training seeds) and written to a tuning file;
a test run reads them from that file only, so it cannot be given a value chosen on test seeds.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from lerobot_contrastive_harness.experiments.results import write_json


@dataclass(frozen=True)
class Role:
    name: str
    data_seed: int
    eval_seed: int


ROLES = {"dev": Role("dev", data_seed=1, eval_seed=200_000), "test": Role("test", data_seed=7, eval_seed=300_000)}
# Seeds on which a value of the project was chosen (what chose it), never a test seed.
CHOSEN_ON_DATA_SEEDS = {0: "the label thresholds (lerobot_contrastive.annotation)"}
CHOSEN_ON_ENV_SEEDS = {(100_000, 100_099): "generator_weight and max_sigma (benchmarks/teacher_pilot.sh)",
                       (1000, 1049): "ema_decay (benchmarks/student_recipe.sh)"}  # fmt: skip

# Values a dev sweep chooses: their default (before any sweep), the setting-(c) recipe that reads them and how a
# command-line string is parsed. best_recipe: the contrastive recipe of the headline and of the held-bias and
# p = 0.5 grids (its candidates are the contrastive recipes of setting_c.CONTRASTIVE).
TUNABLE = {
    "ambient_sigma_min": (0.5, "ambient", float),
    "ambient_sigma_max_low": (0.05, "ambient_low", float),
    "guidance_weight": (1.0, "guided", float),
    "negative_noise_std": (0.08, "binary_noised", float),
    "best_recipe": ("binary", None, str),
}
SELECTION_RULE = ("highest dev avg_max_reward of the one-step student at its default N (4 with a contrast, else 1), "
                  "mean over the sweep's training seeds; ties: the first candidate listed")  # fmt: skip


def check_test_seeds(data_seed: int, eval_seeds: tuple[int, int], dev: dict | None) -> None:
    """Raises ValueError when a test data seed or env seed range was used for a choice (here or by `dev`, the
    tuning file's protocol record)."""
    used_data = dict(CHOSEN_ON_DATA_SEEDS)
    used_env = dict(CHOSEN_ON_ENV_SEEDS)
    if dev:
        used_data[dev["data_seed"]] = "the dev sweep's values (tuning file)"
        used_env[tuple(dev["eval_seeds"])] = "the dev sweep's values (tuning file)"
    if data_seed in used_data:
        raise ValueError(f"test data seed {data_seed} was used to choose {used_data[data_seed]}: pick another")
    lo, hi = eval_seeds
    for (a, b), what in used_env.items():
        if lo <= b and a <= hi:
            raise ValueError(f"test env seeds {lo}..{hi} overlap {a}..{b}, on which {what} was chosen: pick others")


@dataclass(frozen=True)
class Tuning:
    """The tuned values of a grid and where each came from ("given", "dev sweep <file>" or "default")."""

    values: dict
    sources: dict

    def __getitem__(self, key: str):
        return self.values[key]

    def record(self) -> dict:
        return {key: {"value": self.values[key], "source": self.sources[key]} for key in TUNABLE}


def parse_value(key: str, text: str):
    """A command-line string of tunable `key` as its type; ValueError naming the key otherwise."""
    if key not in TUNABLE:
        raise ValueError(f"unknown tuned value {key!r}; known: {sorted(TUNABLE)}")
    try:
        return TUNABLE[key][2](text)
    except ValueError as e:
        raise ValueError(f"{key}: {text!r} is not a {TUNABLE[key][2].__name__}") from e


def read_tuning_file(path: Path) -> dict:
    """The tuning file (`{"protocol": ..., "choices": {key: {...}}}`), empty when there is none."""
    return json.loads(path.read_text()) if path.exists() else {"protocol": None, "choices": {}}


DEFAULT_SOURCE = "default (not swept)"  # the source of a tuned value no sweep chose


def tuning(role: str, given: dict, tuning_file: Path, carried: dict | None = None, carried_from: str = "") -> Tuning:
    """The tuned values of a grid of `role`: dev takes `given` (command line), then the tuning file's choices, then
    the values an earlier report of the grid ran with (`carried`: its "tuning" record, read from `carried_from`;
    where that report's value was not a default), then the defaults; test takes the same but refuses `given`
    values. So a grid on a machine without the dev tuning file trains the recipes its carried rows were made with."""
    if role == "test" and given:
        raise ValueError(f"a test run reads its tuned values from the dev tuning file ({tuning_file}) only; "
                         f"drop {sorted(given)} or choose them with a dev sweep")  # fmt: skip
    choices = read_tuning_file(tuning_file)["choices"]
    values, sources = {}, {}
    for key, (default, _, _) in TUNABLE.items():
        chosen, earlier = choices.get(key, {}), (carried or {}).get(key, {})
        if key in given:
            values[key], sources[key] = given[key], "given"
        elif "value" in chosen:
            values[key], sources[key] = chosen["value"], f"dev sweep ({tuning_file})"
        elif "value" in earlier and earlier.get("source") != DEFAULT_SOURCE:
            values[key], sources[key] = earlier["value"], f"carried from {carried_from} ({earlier.get('source')})"
        else:
            values[key], sources[key] = default, DEFAULT_SOURCE
    return Tuning(values, sources)


def select(candidates: list[dict]) -> dict | None:
    """The chosen candidate (SELECTION_RULE) of `candidates` ({"value", "avg_max_reward", ...}); None while any is
    not evaluated."""
    if not candidates or any(c.get("avg_max_reward") is None for c in candidates):
        return None
    return max(candidates, key=lambda c: c["avg_max_reward"])  # max keeps the first of equal values


def write_choice(tuning_file: Path, key: str, entry: dict, protocol: dict) -> dict:
    """Records the sweep of `key` (`entry`: candidates, chosen value if complete, rule, seeds) in the tuning file;
    a file of another protocol (data seed, env seeds) is an error."""
    data = read_tuning_file(tuning_file)
    if data["protocol"] not in (None, protocol):
        raise ValueError(f"{tuning_file} records sweeps of another protocol {data['protocol']}, not {protocol}")
    data["protocol"] = protocol
    data["choices"][key] = entry
    tuning_file.parent.mkdir(parents=True, exist_ok=True)
    write_json(tuning_file, data)
    return data
