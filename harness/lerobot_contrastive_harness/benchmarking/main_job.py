"""The main job's result file: stage timings and the evaluated score, as `main_job.json`.

`examples/pusht_end_to_end.sh` appends one `<stage> <seconds> <ran|skipped>` line per stage to a timings file and
calls ``python -m lerobot_contrastive_harness.benchmarking.main_job <timings> <eval_info.json> <N> <n_action_steps>
<out.json> [KEY=VALUE ...]`` at the end, which writes the JSON (the schema `render.main_job` reads; the KEY=VALUE
pairs, e.g. the seeds and steps, as its `recipe`) and prints the one-line result.
`parse_split` reads the recipes that `benchmarks/main_job_dev.py` compares, `runs_by_config` groups its runs.
"""

import json
import re
import sys
from pathlib import Path

from lerobot_contrastive_harness.run_info import machine_info


def parse_split(split: str) -> tuple[str, str, list[str], list[str]]:
    """A recipe of the main job, `TxD[,teacher:--FLAG][,distill:--FLAG]...` ->
    (teacher steps, distill steps, teacher flags, distill flags); a ValueError naming the format if it is not one."""
    match = re.fullmatch(r"(\d+)x(\d+)((?:,(?:teacher|distill):--[^,]+)*)", split)
    if match is None:
        raise ValueError(f"{split!r}: a split is TEACHERxDISTILL steps, then any ,teacher:--FLAG or ,distill:--FLAG")
    flags = {"teacher": [], "distill": []}
    for item in match[3].split(",")[1:]:
        stage, flag = item.split(":", 1)
        flags[stage].append(flag)
    return match[1], match[2], flags["teacher"], flags["distill"]


def runs_by_config(runs: list[dict]) -> dict[tuple[str, str], dict[int, dict]]:
    """`main_job_dev` evaluation rows grouped as (split, decoding) -> distillation seed -> row, in row order."""
    by_config: dict[tuple[str, str], dict[int, dict]] = {}
    for run in runs:
        by_config.setdefault((run["split"], run["decoding"]), {})[run["seed"]] = run
    return by_config


def read_timings(path: Path) -> tuple[dict[str, float], list[str]]:
    """`{"<stage>_s": seconds}` in file order, and the stages that were skipped (their outputs existed)."""
    stages, skipped = {}, []
    for line in Path(path).read_text().splitlines():
        name, seconds, status = line.split()
        stages[f"{name}_s"] = round(float(seconds), 1)
        if status == "skipped":
            skipped.append(name)
    return stages, skipped


def report(timings: Path, eval_info: Path, candidates: int, action_steps: int, out: Path,
           command: str = "bash scripts/main.sh", recipe: dict | None = None) -> dict:  # fmt: skip
    """Writes `out` (command, commit, machine, date, wall_s, stages, skipped, recipe, result) and returns it;
    `eval_info` is lerobot-eval's eval_info.json of the policy decoded with `candidates` candidate chunks, executing
    `action_steps` actions of each; `recipe` what the run was trained with (seeds, steps, flags)."""
    stages, skipped = read_timings(timings)
    overall = json.loads(Path(eval_info).read_text())["overall"]
    payload = machine_info() | {
        "command": command,
        "wall_s": round(sum(stages.values()), 1),
        "stages": stages,
        "skipped": skipped,
        "recipe": recipe or {},
        "result": {"avg_max_reward": overall["avg_max_reward"], "pc_success": overall["pc_success"],
                   "n_episodes": overall["n_episodes"], "num_candidates": candidates, "n_action_steps": action_steps},
    }  # fmt: skip
    out.write_text(json.dumps(payload, indent=2) + "\n")
    return payload


def _value(text: str) -> int | str:
    return int(text) if re.fullmatch(r"-?\d+", text) else text


def main(argv: list[str]) -> None:
    timings, eval_info, candidates, action_steps, out, *pairs = argv
    if bad := [p for p in pairs if "=" not in p]:
        raise ValueError(f"{bad}: the recipe is given as KEY=VALUE pairs")
    recipe = {key: _value(value) for key, value in (p.split("=", 1) for p in pairs)}
    payload = report(Path(timings), Path(eval_info), int(candidates), int(action_steps), Path(out), recipe=recipe)
    result = payload["result"]
    print(f"Push-T, {result['n_episodes']} episodes: pc_success {result['pc_success']:.1f} %, "
          f"avg_max_reward {result['avg_max_reward']:.3f} ({payload['wall_s'] / 60:.1f} min; {out})")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])
