"""OGBench goal-conditioned manipulation envs for `lerobot-eval` / `lerobot-train` (`--env.type=ogbench`).

Importing this package registers the `ogbench` EnvConfig with LeRobot and `OGBenchGoal-v0` with gym.
"""

from lerobot_near.core.processor import STATE_WIDTH_HINTS

from .config import OGBenchEnvConfig
from .names import OGBenchTask, resolve_task, supported_env_ids
from .ogbench import GYM_ID, OGBenchGoalEnv, OGBenchSpec, describe, envs_with_state_dim, make_ogbench_env

STATE_WIDTH_HINTS.append(envs_with_state_dim)  # a state of the wrong width names the OGBench env it fits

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
