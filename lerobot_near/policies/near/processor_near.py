"""Pre/post-processing for NEaR: the shared goal-conditioned pipeline (lerobot_near.core.processor).

LeRobot finds ``make_near_pre_post_processors`` here, beside ``configuration_near``, by the policy's name.
"""

from __future__ import annotations

from typing import Any

from lerobot_near.core.processor import make_goal_conditioned_pre_post_processors
from lerobot_near.policies.near.configuration_near import NEaRConfig


def make_near_pre_post_processors(config: NEaRConfig, dataset_stats: dict[str, dict[str, Any]] | None = None):
    """Validate inputs, normalize state / goal / action per ``normalization_mapping``; un-normalize
    actions."""
    return make_goal_conditioned_pre_post_processors(config, dataset_stats)
