"""The batch key every goal-conditioned policy and env here shares."""

# The goal state, in state space: the env's goal observation, normalized with the state statistics.
OBS_GOAL = "observation.goal"
