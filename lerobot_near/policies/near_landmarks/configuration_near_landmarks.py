"""NEaRLandmarksConfig: NEaR under a learned far-goal distance, registered with LeRobot as ``near_landmarks``.

The grid graph (near_graph) knows only the objects' configurations the data visits, and not the arm. This
layer learns a distance d(s, g) over full states from the data's own episodes (temporal_distance.py) and
chooses subgoals among landmark frames with it (landmarks.py): NEaR is handed the landmark near the state that
lies nearest the goal, NEaR itself (energy, refinement, minimum-energy choice, inverse dynamics) unchanged.

Training (``lerobot-train --policy.type=near_landmarks``) adds the distance's regression to NEaR's loss; with
``near_weights_path`` NEaR's weights come from a trained NEaR (or near_graph) checkpoint and stay fixed, and
only the distance trains. The landmarks are drawn from the training frames when the policy is built on a
dataset and saved with the weights (``landmarks_built``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import PreTrainedConfig

from lerobot_near.core.errors import ConfigError
from lerobot_near.policies.near.configuration_near import NEaRConfig


@dataclass
class LandmarksBuild:
    """The landmarks in a checkpoint's weights (filled when the policy is built on a dataset)."""

    num_landmarks: int = 0
    seed: int = 0
    rest_frames: int = 0  # drawn among frames whose objects rest this long (0: among all frames)


@PreTrainedConfig.register_subclass("near_landmarks")
@dataclass
class NEaRLandmarksConfig(NEaRConfig):
    # The distance's object goals are the goal's objects (what OGBench's success tests read); NEaR clamps
    # them.
    goal_groups: list[str] | None = field(default_factory=lambda: ["objects"])

    # --- The distance d(s, g) (temporal_distance.py) --------------------------------------------------------
    distance_hidden_dims: tuple[int, ...] = (256, 256, 256)
    # Targets are capped here (env steps): farther pairs, and random goals, only count as "far".
    distance_max_steps: int = 500
    # Shares of the distance's training pairs whose goal is the goal dims only, and a random frame.
    distance_p_objects: float = 0.5
    distance_p_random: float = 0.2
    # Pairs per optimizer step (drawn from the in-memory dataset, beside NEaR's batch), and the loss weight.
    distance_batch_size: int = 1024
    distance_loss_weight: float = 1.0
    # Each goal dim's arrival radius in observation units, for the object goals' first-arrival targets; from
    # goal_groups on the dataset's dim names (OGBench's success radii) when not given.
    distance_goal_tolerance: list[float] | None = None
    # A trained NEaR (or near_graph) checkpoint: NEaR's weights come from it and stay fixed; only the distance
    # trains. None: NEaR and the distance train together.
    near_weights_path: str | None = None

    # --- The subgoals (landmarks.py) ---------------------------------------------------------------------
    # Build: landmark frames drawn from the training data, the subgoals' candidates.
    landmark_count: int = 2000
    landmark_seed: int = 0
    # Build: landmarks are frames whose objects stay still (within 5 % of their arrival radius) for this many
    # frames, not carried ones (0: any frame).
    landmark_rest_frames: int = 8
    # Run time: candidates are the landmarks within this many steps of the state (by the distance), and the
    # nearest landmark_neighbors (paying their steps beyond it); a goal this close is planned toward directly.
    landmark_reach_steps: float = 60.0
    landmark_neighbors: int = 16
    # Run time: a landmark is handed only if it is this many steps nearer the goal than the state.
    landmark_min_gain: float = 10.0
    landmarks_built: LandmarksBuild | None = None

    def __post_init__(self):
        super().__post_init__()
        if not 0 <= self.distance_p_objects <= 1 or not 0 <= self.distance_p_random < 1:
            raise ConfigError(
                f"distance_p_objects must be in [0, 1] and distance_p_random in [0, 1), got "
                f"{self.distance_p_objects} and {self.distance_p_random}."
            )
        if self.landmark_rest_frames < 0:
            raise ConfigError(
                f"landmark_rest_frames must be >= 0 (0: any frame), got {self.landmark_rest_frames}."
            )
        if min(self.distance_max_steps, self.distance_batch_size, self.landmark_count) < 1:
            raise ConfigError(
                "distance_max_steps, distance_batch_size and landmark_count must be >= 1, got "
                f"{self.distance_max_steps}, {self.distance_batch_size} and {self.landmark_count}."
            )
        if self.landmark_reach_steps <= 0 or self.landmark_neighbors < 1 or self.landmark_min_gain < 0:
            raise ConfigError(
                f"landmark_reach_steps must be > 0, landmark_neighbors >= 1 and landmark_min_gain >= 0, got "
                f"{self.landmark_reach_steps}, {self.landmark_neighbors} and {self.landmark_min_gain}."
            )

    def set_dataset_feature_metadata(self, features: dict) -> None:
        """NEaR's goal dims from goal_groups, then each goal dim's arrival radius from its object's."""
        super().set_dataset_feature_metadata(features)
        if self.distance_goal_tolerance is not None or not self.goal_groups:
            return
        self.distance_goal_tolerance = self.goal_success_radii(
            features,
            "near_landmarks reads each goal dim's arrival radius from its object",
            "--policy.distance_goal_tolerance",
        )

    def validate_features(self) -> None:
        self.check_state_and_action("plans over states")
        if self.goal_dims is None and self.goal_groups and self.landmarks_built is None:
            return  # built from defaults and features alone (LeRobot does): refused when it plans
        if self.goal_dims is None:
            raise ConfigError(
                "near_landmarks' object goals are the goal's object dims, but this config clamps every dim: "
                "give --policy.goal_groups='[objects]' (or --policy.goal_dims)."
            )
        super().validate_features()
        tol = self.distance_goal_tolerance
        if tol is None or len(tol) != len(self.goal_dims) or any(t <= 0 for t in tol):
            raise ConfigError(
                f"near_landmarks needs one arrival radius > 0 per goal dim ({len(self.goal_dims)}), got "
                f"distance_goal_tolerance={tol}: give --policy.goal_groups on a dataset with dim names, or "
                "the radii."
            )
