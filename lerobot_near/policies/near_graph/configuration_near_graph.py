"""NEaRGraphConfig: NEaR with a far-goal layer above it, registered with LeRobot as policy ``near_graph``.

NEaR's window covers ``horizon`` tokens (120 env steps in the shipped recipe); OGBench's longer tasks chain
subtasks over 500-750 steps, and round trips (unlock, open, lock again) that greedy descent toward a clamped
goal cannot make. The layer above (graph.py) hands NEaR a near, real subgoal on the shortest path through the
dataset's goal-space configurations; NEaR itself (energy, refinement, minimum-energy choice, inverse dynamics)
is unchanged, so every NEaR field means what it means there. Training is NEaR's; the graph is read off the
training dataset when the policy is built on one (``lerobot-train --policy.type=near_graph``, or
``lerobot-near-graph`` over a trained NEaR checkpoint) and saved with the weights.

Two kinds of setting: the grid (``graph_cell_radii``, ``graph_cell_sizes``) shapes the graph when it is built,
and the graph then lives in the weights, recorded in ``graph_built``; the reach and the dwell
(``graph_reach_steps``, ``graph_min_dwell``) choose the subgoal at every call, so ``lerobot-eval`` may change
them. A grid flag on a built checkpoint is refused, naming the command that rebuilds the graph.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import PreTrainedConfig

from lerobot_near.core.errors import ConfigError
from lerobot_near.policies.near.configuration_near import NEaRConfig

REBUILD = (
    "lerobot-near-graph --policy_path=<the NEaR checkpoint> --dataset_root=<its training dataset> "
    "--output_dir=<a new folder>"
)


@dataclass
class GraphBuild:
    """What the graph in a checkpoint's weights was built with, and its size (filled by the build)."""

    cell_radii: float = 1.0
    cell_sizes: list[float] = field(default_factory=list)
    num_nodes: int = 0
    num_edges: int = 0


@PreTrainedConfig.register_subclass("near_graph")
@dataclass
class NEaRGraphConfig(NEaRConfig):
    # The layer reads the goal's objects (what OGBench's success tests read), so NEaR clamps those too.
    goal_groups: list[str] | None = field(default_factory=lambda: ["objects"])
    # Build: the grid cell per goal dim, in units of its object's success radius (OGBench's: 0.04 m for a
    # cube, the drawer and the window; a button state is one-hot): nodes this close count as one
    # configuration.
    graph_cell_radii: float = 1.0
    # Run time: how far along the shortest path the subgoal lies, in env steps (the data's steps between
    # arrivals). About one of the data's subtasks ahead works (benchmarks/reports/cpu-1h/far_goal.md: scene
    # 60, puzzle's presses 40); two at a time, or NEaR's whole 120-step window, did not. Once the goal is this
    # close, NEaR plans toward it.
    graph_reach_steps: float = 60.0
    # Run time: subgoals are configurations the data rests in: nodes it stays in at least this many frames per
    # visit (a cube carried through the air passes its cells in a frame or two). 0: any node on the path.
    graph_min_dwell: float = 8.0
    # Build: the grid cell of each goal dim in observation units; resolved from goal_groups on the dataset's
    # dim names (success radius x graph_cell_radii), or given directly with goal_dims.
    graph_cell_sizes: list[float] | None = None
    # The graph in the weights (None: none built yet): its grid and size, read from the checkpoint.
    graph_built: GraphBuild | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.graph_min_dwell < 0:
            raise ConfigError(f"graph_min_dwell must be >= 0 (0: any node), got {self.graph_min_dwell}.")
        if self.graph_cell_radii <= 0 or self.graph_reach_steps <= 0:
            raise ConfigError(
                f"graph_cell_radii and graph_reach_steps must be > 0, got {self.graph_cell_radii} and "
                f"{self.graph_reach_steps}."
            )
        if self.graph_built is not None:
            self._check_built_grid()

    def _check_built_grid(self) -> None:
        """A built graph's grid is in its weights: a flag that asks for another one cannot take effect."""
        built = self.graph_built
        if self.graph_cell_sizes is None:
            self.graph_cell_sizes = list(built.cell_sizes)
        changed = []
        if self.graph_cell_radii != built.cell_radii:
            changed.append(f"graph_cell_radii={self.graph_cell_radii:g} (built with {built.cell_radii:g})")
        if [float(c) for c in self.graph_cell_sizes] != [float(c) for c in built.cell_sizes]:
            changed.append(f"graph_cell_sizes={self.graph_cell_sizes} (built with {built.cell_sizes})")
        if changed:
            raise ConfigError(
                f"{' and '.join(changed)}: this checkpoint's graph ({built.num_nodes} nodes) was built on "
                "that grid and lives in its weights, so a run-time flag cannot change it. Rebuild the graph "
                f"with {REBUILD} --graph_cell_radii=<cells>."
            )
        if built.num_nodes < 0 or built.num_edges < 0:
            raise ConfigError(
                "graph_built's num_nodes and num_edges are sizes (>= 0): leave them to the build."
            )

    def set_dataset_feature_metadata(self, features: dict) -> None:
        """NEaR's goal dims from goal_groups, then each goal dim's cell from its object's success radius."""
        super().set_dataset_feature_metadata(features)
        if self.graph_cell_sizes is not None or not self.goal_groups:
            return
        radii = self.goal_success_radii(
            features,
            "near_graph grids each goal dim by its object's success radius",
            "the cells in observation units (--policy.graph_cell_sizes, or lerobot-near-graph "
            "--graph_cell_sizes)",
        )
        self.graph_cell_sizes = [r * self.graph_cell_radii for r in radii]

    def validate_features(self) -> None:
        """A policy without a graph yet may leave goal_groups unresolved (LeRobot builds policies from their
        defaults and features alone); it is refused when it plans. Its graph's build needs the goal dims."""
        self.check_state_and_action("plans over states")
        if self.goal_dims is None and self.goal_groups and self.graph_built is None:
            return
        if self.goal_dims is None:
            raise ConfigError(
                "near_graph builds its graph over the goal's object dims, but this config clamps every dim: "
                "give --policy.goal_groups='[objects]' (or --policy.goal_dims)."
            )
        super().validate_features()
        if self.graph_cell_sizes is None or len(self.graph_cell_sizes) != len(self.goal_dims):
            raise ConfigError(
                f"near_graph needs one grid cell per goal dim ({len(self.goal_dims)}), got graph_cell_sizes="
                f"{self.graph_cell_sizes}: give --policy.goal_groups on a dataset with dim names, "
                "or the sizes."
            )
        if any(c <= 0 for c in self.graph_cell_sizes):
            raise ConfigError(f"graph_cell_sizes must be > 0, got {self.graph_cell_sizes}.")
