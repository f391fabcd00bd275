"""The goal-conditioned contract that NEaR and the baselines share: the goal key, input checks, state/goal
normalization, the in-memory dataset states, the memory-fed config, strict checkpoint loading and the
errors that reach LeRobot's CLI. Nothing here knows about a particular policy."""
