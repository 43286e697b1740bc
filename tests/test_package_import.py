"""What importing the package costs and what the plugin entry module registers, each in a fresh interpreter."""

import json
import subprocess
import sys


def _run(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_the_grid_runner_and_its_reports_import_neither_torch_nor_lerobot():
    loaded = _run("import sys, json; import lerobot_contrastive_harness.experiments.runner, "
                  "lerobot_contrastive_harness.experiments.grid_c, lerobot_contrastive_harness.benchmarking.render; "
                  "print(json.dumps({m: m in sys.modules for m in ('torch', 'lerobot')}))")  # fmt: skip
    assert loaded == {"torch": False, "lerobot": False}


def test_the_plugin_entry_module_registers_the_policy_and_both_processor_steps():
    found = _run("import json; import lerobot_policy_contrastive; "
                 "from lerobot.configs.policies import PreTrainedConfig; "
                 "from lerobot.processor.pipeline import ProcessorStepRegistry as R; "
                 "print(json.dumps({'policy': 'contrastive_consistency' in PreTrainedConfig.get_known_choices(), "
                 "'steps': sorted(n for n in ('consensus_annotation', 'nearest_bad_chunks') if n in R.list())}))")  # fmt: skip
    assert found == {"policy": True, "steps": ["consensus_annotation", "nearest_bad_chunks"]}
