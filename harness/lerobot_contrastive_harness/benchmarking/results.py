"""Result files of the benchmarks: `<name>.json` + `<name>.md` (with `run_info.machine_info`), Markdown tables."""

import json
from pathlib import Path

from lerobot_contrastive_harness.run_info import machine_info


def write_results(out_dir: Path, name: str, payload: dict, title: str, body: str, note: str = "") -> None:
    """Writes `<name>.json` (machine info + payload) and `<name>.md` (title, machine info, `note`, then `body`)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    info = machine_info()
    (out_dir / f"{name}.json").write_text(json.dumps({**info, "note": note, **payload}, indent=2) + "\n")
    load = ", ".join(f"{x:.2f}" for x in info["load_average_at_end"])
    header = (
        f"Command: `{info['command']}`  \nMachine: {info['machine']}; torch {info['torch']}, "
        + ("not imported by this script" if info["torch_threads"] is None else f"{info['torch_threads']} threads")
        + f"; load average (1/5/15 min) at the end: {load}.\n\n"
    )
    (out_dir / f"{name}.md").write_text(f"# {title}\n\n{header}" + (f"{note}\n\n" if note else "") + body)


def markdown_table(headers: list[str], rows: list[list]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"
