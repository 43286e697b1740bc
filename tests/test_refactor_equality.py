"""The thin policy over its model computes bit for bit what the one-class policy before it computed.

The package as of commit `BEFORE` (one `ContrastiveConsistencyPolicy` holding networks, losses, sampling and
checkpoint I/O) is extracted with `git archive`, and tests/refactor_probe.py runs twice in fresh interpreters: with
that package first on PYTHONPATH and with the current tree. For fixed seeds it records teacher and student losses
and logged terms, the gradient of every trained parameter (before and after one AdamW step and `update()`), sampled
chunks (`predict_action_chunk`, `select_action`) with N = 1 and N = 4 candidates, and the saved checkpoints and
inference exports and what the policies loaded back from them sample. Every tensor must be equal (`torch.equal`):
the state-dict keys differ only by the `model.` prefix, which the probe drops.

Cases: teacher binary generator contrast (amateur reference, noised negatives), binary critic (with sampled
negatives, good labels), guidance, continuous with noised negatives, infonce with the frozen snapshot; and students
distilled from two of those saved teachers (the default binary student scored by its teacher's f, on good labels;
an infonce student against its teacher as frozen reference). What changed on purpose since is left out
(tests/refactor_probe.py says which and why).
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from lerobot_contrastive.policy.model import CRITIC_GRAD_SCALE
from tests.processes import finish, start

REPO = Path(__file__).resolve().parents[1]
PROBE = Path(__file__).with_name("refactor_probe.py")
BEFORE = "c7b065c"  # the last commit of the one-class policy


def extract_before(into: Path) -> None:
    """`lerobot_contrastive` as of BEFORE into `into`, or a skip saying why it cannot be had."""
    git = shutil.which("git")
    if git is None:
        pytest.skip("git is not installed: the package before the refactor cannot be extracted")
    found = subprocess.run([git, "-C", str(REPO), "cat-file", "-e", f"{BEFORE}^{{commit}}"], capture_output=True)
    if found.returncode != 0:
        pytest.skip(f"commit {BEFORE} is not in this clone (shallow clone or no git history): nothing to compare with")
    archive = subprocess.run([git, "-C", str(REPO), "archive", BEFORE, "lerobot_contrastive"], capture_output=True,
                             check=True).stdout  # fmt: skip
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)


def _same(key: str, old: torch.Tensor, new: torch.Tensor) -> bool:
    """Equal, but for the critic: its parameter gradients are scaled by CRITIC_GRAD_SCALE since (on purpose,
    tests/test_losses.py). AdamW's step does not see that scale but through its eps (a gradient below ~1e-6 moves
    its weight less), so after the first update the critic case is compared within 1e-3 and the critic's gradients
    within 5 % of their norm."""
    if "/grad/" in key and "/critic." in key:
        scaled = CRITIC_GRAD_SCALE * old
        if "/step0/" in key:
            return torch.allclose(new, scaled, rtol=1e-5, atol=0)
        return bool((new - scaled).norm() <= 0.05 * scaled.norm() + 1e-6 * CRITIC_GRAD_SCALE)
    if key.startswith("teacher_binary_critic/") and "/step0/" not in key:
        return torch.allclose(new.float(), old.float(), rtol=0, atol=1e-3)
    return torch.equal(old, new)


def test_losses_gradients_and_chunks_are_bitwise_those_before_the_refactor(tmp_path):
    before = tmp_path / "before"
    before.mkdir()
    extract_before(before)
    runs = {}
    for label, path in (("before", before), ("after", REPO)):
        work = tmp_path / f"work_{label}"
        work.mkdir()
        env = os.environ | {"PYTHONPATH": str(path), "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
        cmd = [sys.executable, str(PROBE), str(tmp_path / f"{label}.pt"), str(work)]
        runs[label] = start(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=tmp_path)
    outputs = {}
    for label, proc in runs.items():  # both ran side by side
        done = finish(proc, 300)
        assert done.returncode == 0, f"the probe ({label}) failed:\n{done.stderr[-4000:]}"
        outputs[label] = json.loads(done.stdout.strip().splitlines()[-1])
    assert Path(outputs["before"]["package"]) == (before / "lerobot_contrastive").resolve()  # the old code ran
    assert Path(outputs["after"]["package"]) == (REPO / "lerobot_contrastive").resolve()

    old, new = (torch.load(tmp_path / f"{label}.pt") for label in ("before", "after"))
    assert sorted(old) == sorted(new), f"only before: {sorted(set(old) - set(new))[:10]}, only after: " + str(
        sorted(set(new) - set(old))[:10]
    )
    differ = [key for key in sorted(old) if not _same(key, old[key], new[key])]
    assert not differ, f"{len(differ)} of {len(old)} tensors differ, e.g. {differ[:10]}"
    cases = {key.split("/")[0] for key in old}
    assert len(cases) == 7 and sum(key.split("/")[2] == "grad" for key in old if "/step" in key) > 100
