"""benchmarks/test_suite.py: pytest's counts and --durations read from the test command's output."""

import importlib.util

import pytest

from .conftest import REPO_ROOT

_spec = importlib.util.spec_from_file_location("test_suite_benchmark", REPO_ROOT / "benchmarks" / "test_suite.py")
suite = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(suite)

OUTPUT = """\
created: 2/2 workers
2 workers [287 items]

........s...F...........
============================= slowest 8 durations ==============================
95.21s call     tests/test_examples.py::test_end_to_end_example_imports_annotates_trains_evaluates_and_prints
12.50s setup    tests/test_hub.py::test_pushed_models_hold_what_inference_needs_and_checkpoints_what_resume_needs
101.03s call     tests/test_experiments.py::test_micro_grid_end_to_end_and_resume
0.51s teardown tests/test_hub.py::test_teacher_path_neither_folder_nor_hub_repo_is_a_clear_error

(4 durations < 0.005s hidden.  Use -vv to show these durations.)
=========================== short test summary info ============================
FAILED tests/test_policy.py::test_x - AssertionError: 1 == 2
1 failed, 280 passed, 6 skipped, 3 warnings in 421.07s (0:07:01)
"""


def test_counts_come_from_the_last_summary_line():
    assert suite.summary(OUTPUT) == {"passed": 280, "failed": 1, "skipped": 6, "errors": 0}
    assert suite.summary("== 3 passed, 2 errors in 1.20s ==") == {"passed": 3, "failed": 0, "skipped": 0, "errors": 2}
    with pytest.raises(ValueError, match="no pytest summary line"):
        suite.summary("ERROR: file or directory not found: tests/nope.py\n")


def test_durations_slowest_first_with_their_phase():
    rows = suite.slowest(OUTPUT)
    assert [(r["s"], r["when"]) for r in rows] == [
        (101.03, "call"),
        (95.21, "call"),
        (12.5, "setup"),
        (0.51, "teardown"),
    ]
    assert rows[0]["test"] == "tests/test_experiments.py::test_micro_grid_end_to_end_and_resume"
