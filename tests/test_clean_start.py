"""Console scripts start without a traceback or warning wall (issue: torchcodec's report, pygame's warning)."""

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def torchcodec_loads() -> bool:
    try:
        importlib.import_module("torchcodec")
        return True
    except (ImportError, OSError, RuntimeError):
        return False


def stderr_of(script: str, *args: str) -> str:
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([str(BIN / script), *args], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize("script", ["lerobot-contrastive-annotate", "lerobot-contrastive-corrupt"])
def test_our_console_scripts_start_silently(script):
    """Imports the plugin (gym-pusht, pygame) and LeRobot's parser; nothing may reach stderr."""
    assert stderr_of(script, "--help") == ""


@pytest.mark.slow
@pytest.mark.skipif(
    not torchcodec_loads(), reason="FFmpeg's shared libraries are missing: scripts/setup.sh installs them"
)
def test_stock_lerobot_train_with_the_plugin_starts_silently():
    """lerobot-train imports the plugin and asks LeRobot for a video backend (torchcodec) while parsing."""
    assert stderr_of("lerobot-train", "--policy.type=contrastive_consistency", "--help") == ""
