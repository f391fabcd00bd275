"""lerobot-near: NEaR (Negative Energy as Reward) as a LeRobot plugin.

Importing this package registers everything LeRobot needs to find by name: the `near` policy config,
the processor steps its checkpoints refer to, and the `ogbench` env config (plus the baselines).
"""

__version__ = "0.1.0"

from . import baselines  # noqa: F401  registers policy types "gcbc" and "gciql"
from .configuration_near import NEaRConfig  # registers policy type "near"
from .envs import OGBenchEnvConfig  # registers env type "ogbench"
from .processor_near import make_near_pre_post_processors  # registers NEaR's processor steps

__all__ = ["NEaRConfig", "OGBenchEnvConfig", "baselines", "make_near_pre_post_processors"]
