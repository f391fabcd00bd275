"""lerobot-near: NEaR (Negative Energy as Reward) as a LeRobot plugin.

Importing this package registers everything LeRobot needs to find by name: the policy configs (``near``,
and the baselines ``gcbc`` and ``gciql``), the processor steps their checkpoints refer to, and the
``ogbench`` env config.

    core/       the goal-conditioned contract all policies share
    policies/   near/, near_graph/ (NEaR under a far-goal graph), near_landmarks/ (under a learned distance),
                gcbc/, gciql/
                (and baselines_common/, what the two baselines share)
    envs/       --env.type=ogbench
    datasets/   lerobot-near-collect / lerobot-near-convert
"""

__version__ = "0.1.0"

from lerobot_near.core.processor import (
    make_goal_conditioned_pre_post_processors,  # registers the shared steps
)
from lerobot_near.envs import OGBenchEnvConfig  # registers env type "ogbench"
from lerobot_near.policies import (  # registers "near", "near_graph", "near_landmarks", "gcbc", "gciql"
    GCBCConfig,
    GCIQLConfig,
    NEaRConfig,
    NEaRGraphConfig,
    NEaRLandmarksConfig,
)
from lerobot_near.policies.near import make_near_pre_post_processors

__all__ = [
    "GCBCConfig",
    "GCIQLConfig",
    "NEaRConfig",
    "NEaRGraphConfig",
    "NEaRLandmarksConfig",
    "OGBenchEnvConfig",
    "make_goal_conditioned_pre_post_processors",
    "make_near_pre_post_processors",
]
