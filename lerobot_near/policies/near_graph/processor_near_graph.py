"""Pre/post-processing for near_graph: NEaR's (the graph works in the normalized units NEaR plans in).

LeRobot finds ``make_near_graph_pre_post_processors`` here, beside ``configuration_near_graph``, by the
policy's name.
"""

from __future__ import annotations

from typing import Any

from lerobot_near.core.processor import make_goal_conditioned_pre_post_processors
from lerobot_near.policies.near_graph.configuration_near_graph import NEaRGraphConfig


def make_near_graph_pre_post_processors(
    config: NEaRGraphConfig, dataset_stats: dict[str, dict[str, Any]] | None = None
):
    """Validate inputs, normalize state / goal / action by ``normalization_mapping``; un-normalize actions."""
    return make_goal_conditioned_pre_post_processors(config, dataset_stats)
