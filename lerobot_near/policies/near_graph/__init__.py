"""NEaR with a far-goal layer: a graph over the dataset's goal-space configurations hands NEaR a near, real
subgoal on the shortest path to a goal beyond its window (graph.py). NEaR itself is unchanged.

Importing this package registers the policy type ``near_graph``.
"""

from lerobot_near.policies.near_graph.configuration_near_graph import NEaRGraphConfig
from lerobot_near.policies.near_graph.processor_near_graph import make_near_graph_pre_post_processors

__all__ = ["NEaRGraphConfig", "make_near_graph_pre_post_processors"]
