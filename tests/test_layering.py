"""The tree is the dependency graph: core/ imports no env, dataset tool, policy or tools/ command, so every
policy and tool can stand on it; and no policy imports tools/, so a policy loads without the commands built on
it (read off the modules' own import statements)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).parents[1] / "lerobot_near"


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names}  # `from lerobot_near import tools`
    return names


def _offenders(modules: list[Path], upward: tuple[str, ...]) -> dict[str, list[str]]:
    found = {
        str(m.relative_to(PACKAGE)): sorted(i for i in _imports(m) if i.startswith(upward)) for m in modules
    }
    return {m: i for m, i in found.items() if i}


def test_core_imports_no_env_dataset_tool_or_policy():
    upward = ("lerobot_near.envs", "lerobot_near.datasets", "lerobot_near.policies", "lerobot_near.tools")
    modules = sorted((PACKAGE / "core").glob("*.py"))
    assert len(modules) >= 8  # the scan found core
    assert not _offenders(modules, upward)


def test_no_policy_imports_a_tool():
    modules = sorted((PACKAGE / "policies").rglob("*.py"))
    assert len(modules) >= 15 and (PACKAGE / "tools" / "release.py").is_file()  # the scan found both sides
    assert not _offenders(modules, ("lerobot_near.tools",))


def test_a_width_mismatch_still_names_the_env_it_fits():
    import lerobot_near  # noqa: F401  (registers the envs' width hint)
    from lerobot_near.core.processor import _envs_named

    assert "cube-double" in _envs_named(37) and _envs_named(3) == ""
