"""lerobot-near: NEaR (Negative Energy as Reward) as a LeRobot plugin.

Importing this package registers everything LeRobot needs to find by name: the `near` policy config,
the processor steps its checkpoints refer to, and the `ogbench` env config (plus the baselines).
"""

import os

# MuJoCo picks its GL backend at import time; on a headless machine only EGL works, so choose it unless
# the user already chose something else.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

from .configuration_near import NEaRConfig  # noqa: E402  registers policy type "near"
from .processor_near import make_near_pre_post_processors  # noqa: E402  registers NEaR's processor steps
from .envs import OGBenchEnvConfig  # noqa: E402  registers env type "ogbench"
from . import baselines  # noqa: E402, F401  registers policy types "gcbc" and "gciql"

__all__ = ["NEaRConfig", "OGBenchEnvConfig", "baselines", "make_near_pre_post_processors"]
