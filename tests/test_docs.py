"""The README documents every knob of NEaRConfig and the test command CI runs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from lerobot.configs import PreTrainedConfig

from lerobot_near.policies.near.configuration_near import NEaRConfig

ROOT = Path(__file__).parents[1]


def test_every_config_knob_is_in_the_readme():
    readme = (ROOT / "README.md").read_text()
    inherited = {f.name for f in dataclasses.fields(PreTrainedConfig)} - {"push_to_hub"}
    knobs = [f.name for f in dataclasses.fields(NEaRConfig) if f.name not in inherited]
    missing = [k for k in knobs if f"`{k}`" not in readme]
    assert not missing, f"README.md does not document {missing}"


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    command = ".venv/bin/python -m pytest -q tests"
    assert command in readme and command in ci
