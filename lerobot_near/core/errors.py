"""The one exception type for a bad configuration value of a policy or env this plugin registers.

Deliberately not a ValueError: draccus turns a ValueError or TypeError raised while it builds a config into
"Couldn't instantiate class ... using the given arguments" and drops the message, so ``lerobot-train
--policy.horizon=1`` would never say why. Any other exception keeps its text, which then ends the command's
output (``PreTrainedConfig: NEaR needs horizon >= ...``).
"""


class ConfigError(Exception):
    """A config field has a value the policy or env cannot work with; the message names the fix."""


class CheckpointError(ValueError):
    """A checkpoint folder cannot give the policy its config describes; the message names the file."""


class DatasetFormatError(ValueError):
    """Input or output that does not match the OGBench layout; the message names the problem and the fix."""
