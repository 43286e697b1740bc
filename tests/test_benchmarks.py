"""Smoke runs of the benchmarks (`--quick`): they finish and write the expected rows."""

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LATENCY_ROWS = {
    "cc 1 step", "cc 3 steps", "cc teacher Heun 10", "cc 1 step N=16 critic", "cc 1 step N=16 expert_amateur",
    "cc 1 step N=16 both", "diffusion DDPM 100", "diffusion DDIM 10",
}  # fmt: skip
THROUGHPUT_ROWS = {"cc teacher, k=4", "cc teacher, k=1", "cc distill, k=4", "cc teacher, k=4, binary critic",
                   "diffusion (DDPM)"}  # fmt: skip


def _run(script: str, out: Path) -> dict:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    # One thread: a smoke run on a busy CI box, not a measurement.
    cmd = [sys.executable, str(REPO / "benchmarks" / script), "--quick", "--threads", "1", "--out", str(out)]
    subprocess.run(cmd, check=True, cwd=REPO, env=env, timeout=120)
    return json.loads((out / script.replace(".py", ".json")).read_text())


def _check(out: Path, result: dict, rows: set[str], markdown: str) -> None:
    assert set(result["results"]["cpu"]["rows"]) == rows
    assert result["torch_threads"] == 1 and result["command"].endswith(f"--out {out}")
    text = (out / markdown).read_text()
    assert text.startswith("# ") and "Command: `" in text
    assert all(f"| {row} |" in text for row in rows)


def test_latency_quick(tmp_path):
    result = _run("latency.py", tmp_path)
    _check(tmp_path, result, LATENCY_ROWS, "latency.md")
    assert (tmp_path / "latency.png").read_bytes().startswith(b"\x89PNG")
    assert set(result["results"]["cpu"]["targets"]) == {
        "one step >= 50x faster than DDPM 100", "one step >= 5x faster than DDIM 10", "N=16 (critic) <= 2x N=1",
    }  # fmt: skip


def test_train_throughput_quick(tmp_path):
    result = _run("train_throughput.py", tmp_path)
    _check(tmp_path, result, THROUGHPUT_ROWS, "train_throughput.md")
    assert all(row["samples_per_s"] > 0 for row in result["results"]["cpu"]["rows"].values())
