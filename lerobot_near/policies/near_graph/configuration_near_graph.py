"""NEaRGraphConfig: NEaR with a far-goal layer above it, registered with LeRobot as policy ``near_graph``.

NEaR's window covers ``horizon`` tokens (120 env steps in the shipped recipe); OGBench's longer tasks chain
subtasks over 500-750 steps, and round trips (unlock, open, lock again) that greedy descent toward a clamped
goal cannot make. The layer above (graph.py) hands NEaR a near, real subgoal on the shortest path through the
dataset's goal-space configurations; NEaR itself (energy, refinement, minimum-energy choice, inverse dynamics)
is unchanged, so every NEaR field means what it means there. Training is NEaR's; the graph is read off the
training dataset when the policy is built on one (``lerobot-train --policy.type=near_graph``, or
``lerobot-near-graph`` over a trained NEaR checkpoint) and saved with the weights.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig

from lerobot_near.core.errors import ConfigError
from lerobot_near.policies.near.configuration_near import NEaRConfig


@PreTrainedConfig.register_subclass("near_graph")
@dataclass
class NEaRGraphConfig(NEaRConfig):
    # Grid cell per goal dim, in units of its object's success radius (OGBench's: 0.04 m for a cube, the
    # drawer and the window; a button state is one-hot): nodes this close count as one configuration.
    graph_cell_radii: float = 1.0
    # How far along the shortest path the subgoal lies, in env steps (the data's steps between arrivals).
    # About one of the data's subtasks ahead works (benchmarks/reports/cpu-1h/far_goal.md: scene 60, puzzle's
    # presses 40); two at a time, or NEaR's whole 120-step window, did not. Once the goal is this close, NEaR
    # plans toward it.
    graph_reach_steps: float = 60.0
    # Subgoals are configurations the data rests in: nodes it stays in at least this many frames per visit (a
    # cube carried through the air passes its cells in a frame or two). 0: any node on the path.
    graph_min_dwell: float = 8.0
    # The grid cell of each goal dim in observation units; resolved from goal_groups on the dataset's dim
    # names (success radius x graph_cell_radii), or given directly with goal_dims.
    graph_cell_sizes: list[float] | None = None
    # Sizes of the graph kept in the checkpoint (filled when the graph is built; 0: none yet).
    graph_num_nodes: int = 0
    graph_num_edges: int = 0

    def __post_init__(self):
        super().__post_init__()
        if self.graph_min_dwell < 0:
            raise ConfigError(f"graph_min_dwell must be >= 0 (0: any node), got {self.graph_min_dwell}.")
        if self.graph_cell_radii <= 0 or self.graph_reach_steps <= 0:
            raise ConfigError(
                f"graph_cell_radii and graph_reach_steps must be > 0, got {self.graph_cell_radii} and "
                f"{self.graph_reach_steps}."
            )
        if self.graph_num_nodes < 0 or self.graph_num_edges < 0:
            raise ConfigError(
                "graph_num_nodes and graph_num_edges are sizes (>= 0); leave them to the graph's build."
            )

    def set_dataset_feature_metadata(self, features: dict) -> None:
        """NEaR's goal dims from goal_groups, then each goal dim's cell from its object's success radius."""
        super().set_dataset_feature_metadata(features)
        if self.graph_cell_sizes is not None or not self.goal_groups:
            return
        from lerobot.utils.constants import OBS_STATE

        from lerobot_near.envs.layout import group_of, success_radius

        names = features[OBS_STATE]["names"]
        try:
            radii = [success_radius(group_of(names[d])) for d in self.goal_dims]
        except KeyError as e:
            raise ConfigError(
                f"near_graph grids each goal dim by its object's success radius: {e.args[0]}; clamp only "
                "object groups (--policy.goal_groups='[objects]') or give --policy.graph_cell_sizes."
            ) from None
        self.graph_cell_sizes = [r * self.graph_cell_radii for r in radii]

    def validate_features(self) -> None:
        super().validate_features()
        if self.goal_dims is None:
            raise ConfigError(
                "near_graph builds its graph over the goal's object dims, but this config clamps every dim: "
                "give --policy.goal_groups='[objects]' (or --policy.goal_dims)."
            )
        if self.graph_cell_sizes is None or len(self.graph_cell_sizes) != len(self.goal_dims):
            raise ConfigError(
                f"near_graph needs one grid cell per goal dim ({len(self.goal_dims)}), got graph_cell_sizes="
                f"{self.graph_cell_sizes}: give --policy.goal_groups on a dataset with dim names, "
                "or the sizes."
            )
        if any(c <= 0 for c in self.graph_cell_sizes):
            raise ConfigError(f"graph_cell_sizes must be > 0, got {self.graph_cell_sizes}.")
