"""GCIQL (goal-conditioned implicit Q-learning), OGBench's reference baseline, as LeRobot policy ``gciql``."""

from lerobot_near.policies.gciql.configuration_gciql import GCIQLConfig
from lerobot_near.policies.gciql.processor_gciql import make_gciql_pre_post_processors

__all__ = ["GCIQLConfig", "make_gciql_pre_post_processors"]
