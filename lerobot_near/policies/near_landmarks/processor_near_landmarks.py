"""Pre/post-processing for near_landmarks: NEaR's (the distance works in the normalized units NEaR plans in).

LeRobot finds ``make_near_landmarks_pre_post_processors`` here, beside ``configuration_near_landmarks``, by
the policy's name.
"""

from __future__ import annotations

from typing import Any

from lerobot_near.core.processor import make_goal_conditioned_pre_post_processors
from lerobot_near.policies.near_landmarks.configuration_near_landmarks import NEaRLandmarksConfig


def make_near_landmarks_pre_post_processors(
    config: NEaRLandmarksConfig, dataset_stats: dict[str, dict[str, Any]] | None = None
):
    """Validate inputs, normalize state / goal / action by ``normalization_mapping``; un-normalize actions."""
    return make_goal_conditioned_pre_post_processors(config, dataset_stats)
