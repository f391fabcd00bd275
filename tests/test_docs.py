"""What a user reads works: the README documents every knob, its commands name only flags that exist, its
links resolve, and it runs the test command CI runs."""

from __future__ import annotations

import dataclasses
import json
import re
import shlex
from pathlib import Path

import pytest
from lerobot.configs import PreTrainedConfig
from lerobot.configs.default import EvalConfig

from lerobot_near.datasets.collect import CollectConfig
from lerobot_near.datasets.convert import ConvertConfig
from lerobot_near.envs.config import OGBenchEnvConfig
from lerobot_near.policies.near.configuration_near import NEaRConfig
from lerobot_near.policies.near_graph.configuration_near_graph import NEaRGraphConfig
from lerobot_near.policies.near_landmarks.configuration_near_landmarks import NEaRLandmarksConfig
from lerobot_near.tools.build_graph import BuildGraphConfig
from lerobot_near.tools.diagnostics import DiagnoseConfig
from lerobot_near.tools.release import ReleaseConfig

ROOT = Path(__file__).parents[1]
README = (ROOT / "README.md").read_text()
PLUGIN_COMMANDS = {
    "lerobot-near-collect": CollectConfig,
    "lerobot-near-convert": ConvertConfig,
    "lerobot-near-diagnose": DiagnoseConfig,
    "lerobot-near-release": ReleaseConfig,
    "lerobot-near-graph": BuildGraphConfig,
}
# lerobot-train / lerobot-eval flags of the groups this plugin defines, checked against its configs
GROUPS = {
    "policy": (NEaRGraphConfig, NEaRLandmarksConfig),
    "env": (OGBenchEnvConfig,),
    "eval": (EvalConfig,),
}


def _names(*classes) -> set[str]:
    return {f.name for c in classes for f in dataclasses.fields(c)}


def test_every_config_knob_is_in_the_readme():
    inherited = _names(PreTrainedConfig) - {"push_to_hub"}
    for config in (NEaRConfig, NEaRGraphConfig, NEaRLandmarksConfig):
        # filled by the build, not set by users
        sizes = {"graph_built", "graph_cell_sizes", "landmarks_built"}
        knobs = [f.name for f in dataclasses.fields(config) if f.name not in inherited | sizes]
        missing = [k for k in knobs if f"`{k}`" not in README]
        assert not missing, f"README.md does not document {missing}"


def _commands() -> list[list[str]]:
    """Every command in the README's bash blocks, continuation lines joined, comments dropped."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", README, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #")[0].strip()
            if line and not line.startswith("#"):
                commands.append(shlex.split(line.replace("$(which lerobot-train)", "lerobot-train")))
    return commands


def test_the_readme_commands_name_only_flags_that_exist():
    checked = 0
    for words in _commands():
        program = next((w for w in words if w.startswith("lerobot-")), None)
        flags = [w.split("=")[0][2:] for w in words if w.startswith("--")]
        if program in PLUGIN_COMMANDS:
            names = _names(PLUGIN_COMMANDS[program])
            unknown = set(flags) - names - {"config_path"}  # config_path: LeRobot's parser reads a JSON file
            for path in [w.split("=", 1)[1] for w in words if w.startswith("--config_path=")]:
                assert (ROOT / path).is_file(), f"{' '.join(words)}: no file {path}"
                unknown |= set(json.loads((ROOT / path).read_text())) - names
        elif program in ("lerobot-train", "lerobot-eval"):
            unknown = {
                f
                for f in flags
                if "." in f
                and f.split(".")[0] in GROUPS
                and f.split(".", 1)[1] not in _names(*GROUPS[f.split(".")[0]]) | {"path", "type"}
            }
        else:
            continue
        assert not unknown, f"{' '.join(words)}: no such flag {sorted(unknown)}"
        checked += 1
    assert checked >= 8  # the README's commands were found


@pytest.mark.parametrize("doc", ["README.md", "benchmarks/README.md", "benchmarks/reports/README.md"])
def test_every_relative_link_resolves(doc):
    text = (ROOT / doc).read_text()
    links = [t.split("#")[0] for t in re.findall(r"\]\(([^)]+)\)", text) if not t.startswith(("http", "#"))]
    missing = [t for t in links if not (ROOT / doc).parent.joinpath(t).exists()]
    assert not missing, f"{doc} links to missing {missing}"


def test_the_readme_is_for_users_and_runs_the_ci_test_command():
    lines = README.splitlines()
    assert len(lines) <= 300
    first = "\n".join(lines[:80])
    assert "Results at a glance" in first and "98 ± 1" in first  # the headline, early
    # no issue numbers, no commit hashes
    assert not re.search(r"\bissue \d+|\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,40}\b", README)
    command = ".venv/bin/python -m pytest -q tests"
    assert command in README and command in (ROOT / ".ci" / "run").read_text()


def test_every_benchmarks_module_stays_readable_in_one_sitting():
    modules = sorted((ROOT / "benchmarks").glob("*.py"))
    assert len(modules) >= 15  # the scan found them
    long = {m.name: n for m in modules if (n := len(m.read_text().splitlines())) > 300}
    assert not long, f"benchmarks modules over 300 lines: {long}"
