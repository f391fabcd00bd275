"""Pre/post-processing for GCBC: NEaR's own pipeline, so every policy of this package sees
``observation.state``, ``observation.goal`` (state stats, registered goal step) and ``action`` the same
way."""

from __future__ import annotations

from typing import Any

from lerobot_near.core.processor import make_goal_conditioned_pre_post_processors
from lerobot_near.policies.gcbc.configuration_gcbc import GCBCConfig


def make_gcbc_pre_post_processors(config: GCBCConfig, dataset_stats: dict[str, dict[str, Any]] | None = None):
    """Validate inputs, normalize state / goal / action per ``normalization_mapping``; un-normalize
    actions."""
    # NEaR's factory reads only what GoalConditionedBaselineConfig also defines (features, device,
    # normalization_mapping, state_std_floor).
    return make_goal_conditioned_pre_post_processors(config, dataset_stats)
