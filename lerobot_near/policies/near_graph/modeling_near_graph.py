"""NEaRGraphPolicy: NEaR planning toward the graph's subgoal instead of a goal beyond its window.

At each of NEaR's replanning calls (``planning_goal``, the one hook NEaR plans through) the current state and
the episode's goal are snapped to the graph's nodes (graph.py); while the goal is more than
``graph_reach_steps`` away along the data's shortest path, the goal's object dims are replaced by those of a
real dataset frame at the last node within that reach. NEaR then plans as ever (Eq. 9-12, its goal indices and
minimum-energy choice) and acts through inverse dynamics (Eq. 13).

The graph lives in buffers (``graph_*``), so ``save_pretrained`` writes it into model.safetensors beside
NEaR's weights and ``--policy.path`` loads it with no dataset at hand; its grid and size are in the config
(``graph_built``). Only grid cells go to the host, where the graph's index and Dijkstra run; the subgoal's
values are gathered on the policy's device.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import torch
from lerobot.utils.constants import OBS_STATE
from torch import Tensor

from lerobot_near.core.errors import ConfigError
from lerobot_near.core.processor import feature_normalizer
from lerobot_near.policies.near.modeling_near import NEaRPolicy
from lerobot_near.policies.near_graph.configuration_near_graph import REBUILD, GraphBuild, NEaRGraphConfig
from lerobot_near.policies.near_graph.graph import GOAL, GoalGraph
from lerobot_near.policies.near_graph.graph import TENSORS as GRAPH_BUFFERS

logger = logging.getLogger(__name__)


class NEaRGraphPolicy(NEaRPolicy):
    config_class = NEaRGraphConfig
    name = "near_graph"

    def __init__(self, config: NEaRGraphConfig, dataset_meta=None, dataset_stats=None, **kwargs):
        super().__init__(config, dataset_meta=dataset_meta, dataset_stats=dataset_stats, **kwargs)
        built = None
        if config.graph_built is None and self.memory is not None and dataset_stats is not None:
            built = self._build_graph(dataset_stats)
            config.graph_built = GraphBuild(
                cell_radii=config.graph_cell_radii,
                cell_sizes=list(config.graph_cell_sizes),
                num_nodes=built.num_nodes,
                num_edges=len(built.edges),
            )
        size = config.graph_built or GraphBuild()
        n, e, g = size.num_nodes, size.num_edges, len(config.goal_dims or [])
        shapes = {
            "node_goals": ((n, g), torch.float32),
            "dwell": ((n,), torch.float32),
            "edges": ((e, 2), torch.int32),
            "steps": ((e,), torch.float32),
            "cell": ((g,), torch.float32),
            "origin": ((g,), torch.float32),
        }
        arrays = {} if built is None else built.tensors()
        for key, (shape, dtype) in shapes.items():
            value = torch.as_tensor(arrays[key], dtype=dtype) if arrays else torch.zeros(shape, dtype=dtype)
            self.register_buffer(f"graph_{key}", value)
        self.register_buffer(
            "goal_dim_index", torch.tensor(config.goal_dims or [], dtype=torch.long), persistent=False
        )
        # The graph's index and Dijkstra cache: made once per load (a load replaces the buffers it reads).
        self._graph: GoalGraph | None = None
        self.register_load_state_dict_post_hook(lambda module, _: setattr(module, "_graph", None))
        self._warned_goals: set[tuple[int, ...]] = set()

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
        """The graph from the buffers, made on first use after a load and kept across episodes."""
        if self._graph is None:
            started = time.perf_counter()
            self._graph = GoalGraph.from_tensors(
                {k: getattr(self, f"graph_{k}").cpu().numpy() for k in GRAPH_BUFFERS}
            )
            logger.info(
                "near_graph: graph index of %d nodes made in %.2f s",
                self._graph.num_nodes,
                time.perf_counter() - started,
            )
        return self._graph

    def planning_goal(self, state: Tensor, goal: Tensor) -> tuple[Tensor, dict]:
        """(B, D) normalized state and goal -> the goal NEaR plans toward per row (the episode's goal when
        it is within reach or the data holds no path to it, else the goal with its object dims set to the
        subgoal node's frame), and the choice: the nodes, the cost-to-go, how far (in cells) the state and
        the goal snapped to their nodes, and whether the data holds a path."""
        if self.config.graph_built is None or self.config.graph_built.num_nodes == 0:
            raise ConfigError(
                "this near_graph policy holds no graph: it is read off a training dataset, with "
                f"{REBUILD} (or lerobot-train --policy.type=near_graph --dataset.root=<dataset>)."
            )
        graph, dims, b = self.graph, self.goal_dim_index, state.shape[0]
        objects = torch.cat([state, goal])[:, dims].float()
        cells = torch.round((objects - self.graph_origin) / self.graph_cell).to(torch.int64)
        cells = cells.cpu().numpy()  # the only copy to the host: (2B, G) integers
        nodes, snap = graph.lookup(cells)
        node, goal_node = nodes[:b], nodes[b:]
        reach, dwell = self.config.graph_reach_steps, self.config.graph_min_dwell
        picked = [graph.subgoal(int(a), int(z), reach, dwell) for a, z in zip(node, goal_node, strict=True)]
        sub = np.array([s for s, _ in picked], dtype=np.int64)
        cost = np.array([c for _, c in picked])
        self._warn_far_goals(cells[b:], snap[b:])
        target = goal.clone()
        far = np.flatnonzero(sub != GOAL)
        if len(far):
            rows = torch.as_tensor(far, device=goal.device)
            picked_nodes = torch.as_tensor(sub[far], device=goal.device)
            target[rows[:, None], dims[None, :]] = self.graph_node_goals[picked_nodes].to(goal.dtype)
        info = {
            "node": torch.as_tensor(node),
            "goal_node": torch.as_tensor(goal_node),
            "subgoal_node": torch.as_tensor(sub),
            "cost_to_go": torch.as_tensor(cost),
            "snap_cells": torch.as_tensor(snap[:b]),
            "goal_snap_cells": torch.as_tensor(snap[b:]),
            "has_path": torch.as_tensor(np.isfinite(cost)),
        }
        return target, info

    def _warn_far_goals(self, goal_cells: np.ndarray, goal_snap: np.ndarray) -> None:
        """Once per goal: a goal more than a cell from every configuration of the data is planned toward
        through its nearest one."""
        for key, snap in zip(map(tuple, goal_cells.tolist()), goal_snap.tolist(), strict=True):
            if snap > 1 and key not in self._warned_goals:
                self._warned_goals.add(key)
                logger.warning(
                    "near_graph: the goal lies %d cells from every configuration of the training data; its "
                    "subgoals lead to the nearest one, and NEaR plans the rest toward the goal itself.",
                    snap,
                )
