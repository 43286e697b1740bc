"""The research harness of the paper reproduction: the comparison grids and their reports (`experiments`), the
benchmarks' helpers and the docs' results tables (`benchmarking`), where a result file came from (`run_info`).

A distribution of its own (harness/pyproject.toml) beside the plugin `lerobot_contrastive`: the harness imports
the plugin, the plugin never imports the harness, and the plugin's wheel does not ship it. Importing it imports
neither torch nor LeRobot; like the plugin's package it first installs ``lerobot_contrastive.quiet``'s filter.
"""

from lerobot_contrastive import quiet  # noqa: F401  (silences pygame's import warning)
