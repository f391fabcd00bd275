"""OGBench goal-conditioned manipulation envs for `lerobot-eval` / `lerobot-train` (`--env.type=ogbench`).

Importing this package registers the `ogbench` EnvConfig with LeRobot and `OGBenchGoal-v0` with gym.
"""

from .config import OGBenchEnvConfig
from .names import OGBenchTask, resolve_task, supported_env_ids
from .ogbench import GYM_ID, OGBenchGoalEnv, OGBenchSpec, describe, make_ogbench_env

__all__ = [
    "GYM_ID",
    "OGBenchEnvConfig",
    "OGBenchGoalEnv",
    "OGBenchSpec",
    "OGBenchTask",
    "describe",
    "make_ogbench_env",
    "resolve_task",
    "supported_env_ids",
]
