"""NEaR under a learned far-goal distance: d(s, g) over full states, learnt from the data's own episodes
(temporal_distance.py), chooses the landmark frame near the state that lies nearest a goal beyond NEaR's
window (landmarks.py), and NEaR plans toward it. NEaR itself is unchanged.

Importing this package registers the policy type ``near_landmarks``.
"""

from lerobot_near.policies.near_landmarks.configuration_near_landmarks import NEaRLandmarksConfig
from lerobot_near.policies.near_landmarks.processor_near_landmarks import (
    make_near_landmarks_pre_post_processors,
)

__all__ = ["NEaRLandmarksConfig", "make_near_landmarks_pre_post_processors"]
