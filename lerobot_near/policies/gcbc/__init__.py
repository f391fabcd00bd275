"""GCBC (goal-conditioned behaviour cloning), OGBench's reference baseline, as LeRobot policy ``gcbc``."""

from lerobot_near.policies.gcbc.configuration_gcbc import GCBCConfig
from lerobot_near.policies.gcbc.processor_gcbc import make_gcbc_pre_post_processors

__all__ = ["GCBCConfig", "make_gcbc_pre_post_processors"]
