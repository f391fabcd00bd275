"""NEaRGraphPolicy: NEaR planning toward the graph's subgoal instead of a goal beyond its window.

Before each of NEaR's replanning calls the current state and the episode's goal are snapped to the graph's
nodes (graph.py); while the goal is more than ``graph_reach_steps`` away along the data's shortest path, the
goal's object dims are replaced by those of a real dataset frame at the last node within that reach. NEaR
then plans as ever (Eq. 9-12, its goal indices and minimum-energy choice) and acts through inverse dynamics
(Eq. 13).

The graph lives in buffers (``graph_*``), so ``save_pretrained`` writes it into model.safetensors beside
NEaR's weights and ``--policy.path`` loads it with no dataset at hand; their sizes are in the config.
"""

from __future__ import annotations

import numpy as np
import torch
from lerobot.utils.constants import OBS_STATE
from torch import Tensor

from lerobot_near.core.errors import ConfigError
from lerobot_near.core.processor import feature_normalizer
from lerobot_near.policies.near.modeling_near import NEaRPolicy
from lerobot_near.policies.near.planning import Plan
from lerobot_near.policies.near_graph.configuration_near_graph import NEaRGraphConfig
from lerobot_near.policies.near_graph.graph import GOAL, GoalGraph
from lerobot_near.policies.near_graph.graph import TENSORS as GRAPH_BUFFERS


class NEaRGraphPolicy(NEaRPolicy):
    config_class = NEaRGraphConfig
    name = "near_graph"
    # NEaR's, and the nodes' cells an earlier version kept (each is its own frame's: from_tensors derives it)
    upgradable_keys = NEaRPolicy.upgradable_keys + ("graph_cells",)

    def __init__(self, config: NEaRGraphConfig, dataset_meta=None, dataset_stats=None, **kwargs):
        super().__init__(config, dataset_meta=dataset_meta, dataset_stats=dataset_stats, **kwargs)
        built = None
        if config.graph_num_nodes == 0:
            if self.memory is None or dataset_stats is None:
                raise ConfigError(
                    "near_graph plans through a graph read off its training dataset, but this config holds "
                    "none (graph_num_nodes=0) and no dataset was given: build one over a trained NEaR "
                    "checkpoint with lerobot-near-graph --policy_path=<checkpoint> "
                    "--dataset.repo_id=<its dataset>, or train with lerobot-train --policy.type=near_graph "
                    "on a dataset."
                )
            built = self._build_graph(dataset_stats)
            config.graph_num_nodes, config.graph_num_edges = built.num_nodes, len(built.edges)
        n, e, g = config.graph_num_nodes, config.graph_num_edges, len(config.goal_dims)
        shapes = {
            "node_goals": ((n, g), torch.float32),
            "dwell": ((n,), torch.float32),
            "edges": ((e, 2), torch.int32),
            "steps": ((e,), torch.float32),
            "cell": ((g,), torch.float32),
            "origin": ((g,), torch.float32),
        }
        for key, (shape, dtype) in shapes.items():
            value = (
                torch.zeros(shape, dtype=dtype)
                if built is None
                else torch.as_tensor(built.tensors()[key], dtype=dtype)
            )
            self.register_buffer(f"graph_{key}", value)
        self.register_buffer(
            "goal_dim_index", torch.tensor(config.goal_dims, dtype=torch.long), persistent=False
        )

    def _build_graph(self, dataset_stats) -> GoalGraph:
        """The graph over the training frames' goal dims, in the normalized units NEaR plans in; the grid is
        the config's cells (observation units) aligned on the observation's zero."""
        cfg = self.config
        normalize = feature_normalizer(
            dataset_stats, OBS_STATE, cfg.normalization_mapping["STATE"], cfg.state_std_floor
        )
        zero, one = normalize(torch.zeros(cfg.state_dim)), normalize(torch.ones(cfg.state_dim))
        dims = list(cfg.goal_dims)
        cell = torch.tensor(cfg.graph_cell_sizes) * (one - zero)[dims]
        values = self.memory.states[:, dims].numpy()
        return GoalGraph.build(values, self.memory.episode_start.numpy(), cell.numpy(), zero[dims].numpy())

    @property
    def graph(self) -> GoalGraph:
        """The graph from the buffers, read once per rollout (``reset`` drops it: loaded weights are seen)."""
        if self._graph is None:
            self._graph = GoalGraph.from_tensors(
                {k: getattr(self, f"graph_{k}").cpu().numpy() for k in GRAPH_BUFFERS}
            )
        return self._graph

    def reset(self):
        super().reset()
        self._graph = None
        self._subgoal_log: dict | None = None

    def subgoals(self, state: Tensor, goal: Tensor) -> tuple[Tensor, dict]:
        """(B, D) normalized state and goal -> the goal NEaR plans toward per row (the episode's goal when
        it is within reach, else the goal with its object dims set to the subgoal node's), and the choice."""
        graph, dims = self.graph, self.goal_dim_index
        node = graph.node_of(state[:, dims].float().cpu().numpy())
        goal_node = graph.node_of(goal[:, dims].float().cpu().numpy())
        reach, dwell = self.config.graph_reach_steps, self.config.graph_min_dwell
        picked = [graph.subgoal(int(a), int(b), reach, dwell) for a, b in zip(node, goal_node, strict=True)]
        sub = np.array([s for s, _ in picked])
        target = goal.clone()
        far = sub != GOAL
        if far.any():
            rows = torch.as_tensor(np.flatnonzero(far), device=goal.device)
            values = torch.as_tensor(graph.node_goals[sub[far]], device=goal.device, dtype=goal.dtype)
            target[rows[:, None], dims[None, :]] = values
        info = {
            "node": torch.as_tensor(node),
            "goal_node": torch.as_tensor(goal_node),
            "subgoal_node": torch.as_tensor(sub),
            "cost_to_go": torch.tensor([c for _, c in picked]),
        }
        return target, info

    def _make_plan(self, goal: Tensor, previous: Plan | None = None) -> Plan:
        target, self._subgoal_log = self.subgoals(self._history[-1], goal)
        return super()._make_plan(target, previous)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        action = super().select_action(batch, **kwargs)
        if self._subgoal_log is not None:  # a plan was made at this step: log what it headed for
            self.plan_log[-1].update(self._subgoal_log)
            self._subgoal_log = None
        return action
