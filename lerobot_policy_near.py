"""Import shim: LeRobot's plugin discovery imports the distribution name, which is this module."""

import lerobot_near  # noqa: F401  (registers the `near` policy, its processor steps and the `ogbench` env)
