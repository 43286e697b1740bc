"""Console scripts start without a traceback or warning wall (torchcodec's loading report, pygame's warning), and
stock lerobot-train finds the plugin's policy."""

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
from tests.processes import run_command

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def torchcodec_loads() -> bool:
    try:
        importlib.import_module("torchcodec")
        return True
    except (ImportError, OSError, RuntimeError):
        return False


def help_of(script: str, *args: str) -> subprocess.CompletedProcess:
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = run_command([str(BIN / script), *args, "--help"], 120, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


@pytest.fixture(scope="module")
def train_help() -> subprocess.CompletedProcess:
    """`lerobot-train --policy.type=contrastive_consistency --help`, run once for the tests below."""
    return help_of("lerobot-train", "--policy.type=contrastive_consistency")


@pytest.mark.slow
@pytest.mark.parametrize("script", ["lerobot-contrastive-annotate", "lerobot-contrastive-corrupt"])
def test_our_console_scripts_start_silently(script):
    """Imports the plugin (gym-pusht, pygame) and LeRobot's parser; nothing may reach stderr."""
    assert help_of(script).stderr == ""


def test_stock_lerobot_train_discovers_the_plugin(train_help):
    assert "--policy.teacher_path" in train_help.stdout and "--policy.decoding.num_candidates" in train_help.stdout


@pytest.mark.slow
@pytest.mark.skipif(
    not torchcodec_loads(), reason="FFmpeg's shared libraries are missing: scripts/setup.sh installs them"
)
def test_stock_lerobot_train_with_the_plugin_starts_silently(train_help):
    """lerobot-train imports the plugin and asks LeRobot for a video backend (torchcodec) while parsing."""
    assert train_help.stderr == ""
