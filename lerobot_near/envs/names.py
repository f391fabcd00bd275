"""Which OGBench names `--env.task` accepts, and the env each one means.

OGBench names a *dataset* `<env>-<type>-<version>` (`cube-single-play-v0`) and builds its env by dropping the
type word (`cube-single-v0`); `-oraclerep` datasets use the same env with a low-dimensional goal. We accept
env and dataset names alike, so a training run's `--dataset` name can be reused as `--env.task`.

In scope: OGBench's state-based, goal-conditioned manipulation envs (cube-*, scene, puzzle-*), read from
OGBench's own gym registry so new ones appear by themselves. Out of scope, with a clear error: `visual-*`
(pixel observations, not a state planner's input) and `*-singletask-*` (reward-based, one fixed task: they
ignore `task_id`, so the five-task goal-conditioned protocol does not apply).
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_near.core.errors import ConfigError

DATASET_TYPES = ("play", "noisy")  # the dataset kinds OGBench publishes for its manipulation envs
_ORACLE_REP = "oraclerep"


@dataclass(frozen=True)
class OGBenchTask:
    """A resolved `--env.task`: the OGBench env, and the name to hand to `make_env_and_datasets`."""

    env_id: str  # e.g. "cube-single-v0"
    # a dataset-style name `ogbench.make_env_and_datasets` turns into that env (the same for all names of one
    # env, so play/noisy/env names share one probe cache entry)
    make_name: str
    oracle_rep: bool  # goal is OGBench's oracle representation (object positions only)

    @property
    def suite(self) -> str:
        """LeRobot's task group (`per_task[].task_group`, `per_group` key, video folder prefix)."""
        stem = self.env_id.rsplit("-", 1)[0]
        return f"{stem}-{_ORACLE_REP}" if self.oracle_rep else stem


def supported_env_ids() -> list[str]:
    """OGBench's state-based goal-conditioned manipulation env ids, as registered by OGBench itself."""
    import gymnasium as gym

    from .headless import import_ogbench

    import_ogbench()  # registers OGBench's envs

    return sorted(
        env_id
        for env_id, spec in gym.registry.items()
        if isinstance(spec.entry_point, str)
        and spec.entry_point.startswith("ogbench.manipspace")
        and not env_id.startswith("visual-")
        and "singletask" not in env_id
    )


def resolve_task(name: str) -> OGBenchTask:
    """Map an env or dataset name to its env, the way `ogbench.make_env_and_datasets` does.

    Raises ConfigError naming the supported envs when `name` is none of them.
    """
    supported = supported_env_ids()
    words = name.split("-")
    oracle_rep = len(words) >= 4 and words[-2] == _ORACLE_REP
    core = words[:-2] + words[-1:] if oracle_rep else words
    if name in supported:
        env_id = name
    elif len(core) >= 3 and core[-2] in DATASET_TYPES:
        env_id = "-".join(core[:-2] + core[-1:])
    else:
        env_id = None
    if env_id not in supported:
        raise ConfigError(_unknown_message(name, supported))
    stem, version = env_id.rsplit("-", 1)
    words = [stem, DATASET_TYPES[0]] + ([_ORACLE_REP] if oracle_rep else []) + [version]
    return OGBenchTask(env_id=env_id, make_name="-".join(words), oracle_rep=oracle_rep)


def _unknown_message(name: str, supported: list[str]) -> str:
    why = ""
    if name.startswith("visual-"):
        why = " Pixel-based (visual-*) envs are not supported: this env serves state observations."
    elif "singletask" in name:
        why = " Single-task (reward-based) envs are not supported: they ignore task_id and have no goal."
    return (
        f"Unknown OGBench env or dataset name {name!r}.{why} Supported env names: {', '.join(supported)}. "
        f"Dataset names map to their env, e.g. '<env stem>-{DATASET_TYPES[0]}-v0', "
        f"'<env stem>-{DATASET_TYPES[1]}-v0' or '<env stem>-{DATASET_TYPES[0]}-{_ORACLE_REP}-v0' "
        f"(cube-single-play-v0 -> cube-single-v0)."
    )
