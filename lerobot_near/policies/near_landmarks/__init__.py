"""NEaR under a learned far-goal distance: d(s, g) over full states, learnt from the data's own episodes
(temporal_distance.py), and a graph over landmark frames whose edges it weighs (landmarks.py) hand NEaR the
next landmark on the way to a goal beyond its window. NEaR itself is unchanged.

Importing this package registers the policy type ``near_landmarks``.
"""

from lerobot_near.policies.near_landmarks.configuration_near_landmarks import NEaRLandmarksConfig
from lerobot_near.policies.near_landmarks.processor_near_landmarks import (
    make_near_landmarks_pre_post_processors,
)

__all__ = ["NEaRLandmarksConfig", "make_near_landmarks_pre_post_processors"]
