"""OGBench's goal-conditioned baselines as LeRobot policies, for side-by-side runs with NEaR.

Importing this package registers the policy types ``gcbc`` and ``gciql`` (their configs; LeRobot imports
the sibling ``modeling_*`` / ``processor_*`` modules by name when it needs them).
"""

from lerobot_near.baselines.gcbc import GCBCConfig, make_gcbc_pre_post_processors
from lerobot_near.baselines.gciql import GCIQLConfig, make_gciql_pre_post_processors

__all__ = ["GCBCConfig", "GCIQLConfig", "make_gcbc_pre_post_processors", "make_gciql_pre_post_processors"]
