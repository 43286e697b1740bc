"""The README's main job (examples/pusht_end_to_end.sh) end to end on the real demos, with a tiny budget."""

import os
import subprocess
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "pusht_end_to_end.sh"


def test_end_to_end_example_imports_annotates_trains_evaluates_and_prints(pusht_zarr, tmp_path):
    env = os.environ | {
        "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",
        "ZARR": str(pusht_zarr), "OUT": str(tmp_path / "out"), "TEACHER_STEPS": "2", "DISTILL_STEPS": "2",
        "EVAL_EPISODES": "2", "CANDIDATES": "4",
    }  # fmt: skip
    proc = subprocess.run(["bash", str(EXAMPLE)], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Push-T, 2 episodes: pc_success" in proc.stdout
    out = tmp_path / "out"
    assert (out / "data/pusht_annotated/meta/quality/episodes.parquet").exists()
    assert (out / "distill/checkpoints/last/pretrained_model/model.safetensors").exists()
    # A rerun skips the finished stages and evaluates again.
    rerun = subprocess.run(["bash", str(EXAMPLE)], capture_output=True, text=True, env=env, timeout=600)
    assert rerun.returncode == 0 and "Start offline training" not in rerun.stdout + rerun.stderr
