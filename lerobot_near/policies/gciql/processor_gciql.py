"""Pre/post-processing for GCIQL: NEaR's own pipeline, so every policy of this package sees
``observation.state``, ``observation.goal`` (state stats, registered goal step) and ``action`` the same
way."""

from __future__ import annotations

from typing import Any

from lerobot_near.core.processor import make_goal_conditioned_pre_post_processors
from lerobot_near.policies.gciql.configuration_gciql import GCIQLConfig


def make_gciql_pre_post_processors(
    config: GCIQLConfig, dataset_stats: dict[str, dict[str, Any]] | None = None
):
    """Validate inputs, normalize state / goal / action per ``normalization_mapping``; un-normalize
    actions."""
    # NEaR's factory reads only what GoalConditionedBaselineConfig also defines (features, device,
    # normalization_mapping, state_std_floor).
    return make_goal_conditioned_pre_post_processors(config, dataset_stats)
