"""NEaR (Negative Energy as Reward): energy over state windows, planning by refinement, inverse dynamics.

Importing this package registers the policy type ``near`` (its config; LeRobot imports the sibling
``modeling_near`` / ``processor_near`` modules by name when it needs them).
"""

from lerobot_near.policies.near.configuration_near import NEaRConfig
from lerobot_near.policies.near.processor_near import make_near_pre_post_processors

__all__ = ["NEaRConfig", "make_near_pre_post_processors"]
