"""The policies this plugin registers with LeRobot: ``near``, ``near_graph`` (NEaR under a far-goal graph),
``near_landmarks`` (NEaR under a learned far-goal distance)
and OGBench's goal-conditioned baselines ``gcbc`` and ``gciql``, for side-by-side runs. Each lives in its own
package (``configuration_*``, ``modeling_*``, ``processor_*``); all of them stand on ``lerobot_near.core``.
"""

from lerobot_near.policies.gcbc import GCBCConfig, make_gcbc_pre_post_processors
from lerobot_near.policies.gciql import GCIQLConfig, make_gciql_pre_post_processors
from lerobot_near.policies.near import NEaRConfig, make_near_pre_post_processors
from lerobot_near.policies.near_graph import NEaRGraphConfig, make_near_graph_pre_post_processors
from lerobot_near.policies.near_landmarks import (
    NEaRLandmarksConfig,
    make_near_landmarks_pre_post_processors,
)

__all__ = [
    "GCBCConfig",
    "GCIQLConfig",
    "NEaRConfig",
    "NEaRGraphConfig",
    "NEaRLandmarksConfig",
    "make_gcbc_pre_post_processors",
    "make_gciql_pre_post_processors",
    "make_near_graph_pre_post_processors",
    "make_near_landmarks_pre_post_processors",
    "make_near_pre_post_processors",
]
