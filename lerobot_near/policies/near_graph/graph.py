"""A graph over the dataset's goal-space configurations: where NEaR's window cannot see the goal, the next
near, real subgoal on the shortest path to it.

Nodes are the goal dims (the objects a success test reads) quantised on a grid whose cell is about a success
radius (``round(x / cell)`` in the observation's own units, so a one-hot button state is exact). Edges join
the configurations the data visits one after another within an episode, weighted by the env steps between
their arrivals (the mean over every time the data made that move). Dijkstra from the episode's goal gives
every node's cost-to-go and its next hop; the subgoal is the last node on that path within ``reach`` steps of
the current one. Nothing is learnt: the graph is read off the data once, and what it needs at run time is six
arrays (``GoalGraph.tensors``), kept in the checkpoint next to NEaR's weights; each node's cell is not among
them, since it is its own frame's cell.

A ``GoalGraph`` is made once per loaded checkpoint: its cell index (a dict for the cells the data holds, a
k-d tree for the nearest node to any other) and its Dijkstra results (one per goal node) last across episodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

TENSORS = ("node_goals", "dwell", "edges", "steps", "cell", "origin")
GOAL = -1  # subgoal() result: the episode's goal itself is within reach (or nothing better is known)


def quantise(goal_values: np.ndarray, cell: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(F, G) goal-dim values -> (F, G) integer grid cells, the grid aligned on ``origin`` (where 0 lies)."""
    return np.rint((goal_values - origin) / cell).astype(np.int64)


@dataclass
class GoalGraph:
    """``cells`` (N, G) the grid cell of each node; ``node_goals`` (N, G) the goal-dim values of one real
    frame in it (the frame nearest the node's mean); ``dwell`` (N,) the mean frames the data stays in it per
    visit; ``edges`` (E, 2) (from, to); ``steps`` (E,) env steps along it; ``cell`` and ``origin`` (G,) the
    grid, in the same units as the values."""

    cells: np.ndarray
    node_goals: np.ndarray
    dwell: np.ndarray
    edges: np.ndarray
    steps: np.ndarray
    cell: np.ndarray
    origin: np.ndarray

    def __post_init__(self):
        n = len(self.cells)
        self._index = {tuple(c): i for i, c in enumerate(self.cells.tolist())}
        self._reverse = csr_matrix(
            (self.steps.astype(np.float64), (self.edges[:, 1], self.edges[:, 0])), shape=(n, n)
        )
        self._to_goal: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._tree: cKDTree | None = None  # built on the first lookup outside every node's cell

    @property
    def num_nodes(self) -> int:
        return len(self.cells)

    @classmethod
    def build(
        cls, goal_values: np.ndarray, episode_start: np.ndarray, cell: np.ndarray, origin: np.ndarray
    ) -> GoalGraph:
        """From every frame's goal-dim values (F, G), in frame order, and its episode's first frame (F,)."""
        goal_values = np.asarray(goal_values, dtype=np.float32)
        cell, origin = np.asarray(cell, dtype=np.float32), np.asarray(origin, dtype=np.float32)
        episode_start = np.asarray(episode_start)
        if goal_values.ndim != 2 or len(goal_values) != len(episode_start) or len(goal_values) == 0:
            raise ValueError(
                f"GoalGraph.build needs (F, G) goal values and one episode start per frame; got "
                f"{goal_values.shape} and {episode_start.shape}."
            )
        if cell.shape != (goal_values.shape[1],) or (cell <= 0).any():
            raise ValueError(
                f"the grid needs one positive cell size per goal dim ({goal_values.shape[1]}), got {cell}."
            )
        cells, node = np.unique(quantise(goal_values, cell, origin), axis=0, return_inverse=True)
        node = node.reshape(-1)
        n = len(cells)
        # one real frame per node: the one nearest the node's mean
        counts = np.bincount(node, minlength=n).astype(np.float64)
        mean = np.stack(
            [np.bincount(node, goal_values[:, g], minlength=n) for g in range(goal_values.shape[1])], 1
        )
        mean /= counts[:, None]
        gap = (((goal_values - mean[node]) / cell) ** 2).sum(1)
        order = np.lexsort((gap, node))
        first = np.ones(len(order), dtype=bool)
        first[1:] = node[order][1:] != node[order][:-1]
        node_goals = goal_values[order[first]]
        # arrivals: an episode's first frame, and every frame whose node differs from the frame before
        frame = np.arange(len(node))
        arrival = (frame == episode_start) | np.r_[True, node[1:] != node[:-1]]
        at = frame[arrival]
        move = episode_start[at][1:] == episode_start[at][:-1]  # consecutive arrivals inside one episode
        src, dst, dt = node[at][:-1][move], node[at][1:][move], np.diff(at)[move]
        pair, edge_of = np.unique(np.stack([src, dst], 1), axis=0, return_inverse=True)
        edge_of = edge_of.reshape(-1)
        steps = np.bincount(edge_of, dt.astype(np.float64)) / np.bincount(edge_of)
        dwell = counts / np.bincount(node[at], minlength=n)
        return cls(
            cells.astype(np.int32),
            node_goals,
            dwell.astype(np.float32),
            pair.astype(np.int32),
            steps.astype(np.float32),
            cell,
            origin,
        )

    def tensors(self) -> dict[str, np.ndarray]:
        """What the checkpoint keeps (see ``from_tensors``)."""
        return {k: getattr(self, k) for k in TENSORS}

    @classmethod
    def from_tensors(cls, arrays: dict) -> GoalGraph:
        """The graph again; each node's cell is that of its frame (``node_goals``), exactly as built."""
        arrays = {k: np.asarray(arrays[k]) for k in TENSORS}
        cells = quantise(arrays["node_goals"], arrays["cell"], arrays["origin"]).astype(np.int32)
        return cls(cells, **arrays)

    def cells_of(self, goal_values: np.ndarray) -> np.ndarray:
        """(B, G) goal-dim values -> (B, G) their grid cells."""
        return quantise(np.asarray(goal_values, dtype=np.float32), self.cell, self.origin)

    def lookup(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, G) grid cells -> (B,) their node and (B,) the snap, in cells (L1): 0 where the cell is a
        node's, else the distance to the nearest node (the lowest node index among equally near ones)."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, self.cells.shape[1])
        nodes = np.array([self._index.get(tuple(c), -1) for c in cells.tolist()], dtype=np.int64)
        snap = np.zeros(len(cells), dtype=np.int64)
        miss = np.flatnonzero(nodes < 0)
        if len(miss):
            if self._tree is None:
                self._tree = cKDTree(self.cells, balanced_tree=False)
            nearest, _ = self._tree.query(cells[miss], p=1)
            # L1 distances between cells are integers: the ball half a cell wider holds exactly the nearest
            ties = self._tree.query_ball_point(cells[miss], r=nearest + 0.5, p=1)
            nodes[miss] = [min(t) for t in ties]
            snap[miss] = np.rint(nearest)
        return nodes, snap

    def node_of(self, goal_values: np.ndarray) -> np.ndarray:
        """(B, G) goal-dim values -> (B,) their node: their cell's node, else the nearest node (in cells)."""
        return self.lookup(self.cells_of(goal_values))[0]

    def to_goal(self, goal_node: int) -> tuple[np.ndarray, np.ndarray]:
        """(N,) steps from every node to ``goal_node`` (inf: no path in the data) and (N,) the next node on
        the way (-9999 at the goal and where there is no path). Cached: one Dijkstra per goal."""
        if goal_node not in self._to_goal:
            cost, nxt = dijkstra(
                self._reverse, directed=True, indices=int(goal_node), return_predecessors=True
            )
            self._to_goal[goal_node] = (cost, nxt)
        return self._to_goal[goal_node]

    def subgoal(self, node: int, goal_node: int, reach: float, min_dwell: float = 0.0) -> tuple[int, float]:
        """The last node on the shortest path from ``node`` to ``goal_node`` at most ``reach`` steps on whose
        data stays there ``min_dwell`` frames per visit or more (a configuration at rest, not one passed
        through on the way), else the first such node beyond the reach; GOAL when that is the goal itself, or
        when the data holds no path. Also the cost-to-go from ``node``."""
        cost, nxt = self.to_goal(goal_node)
        if not np.isfinite(cost[node]) or node == goal_node:
            return GOAL, float(cost[node])
        path = [node]
        while nxt[path[-1]] >= 0:
            path.append(int(nxt[path[-1]]))
        resting = [n for n in path[1:] if n == goal_node or self.dwell[n] >= min_dwell]
        within = [n for n in resting if cost[node] - cost[n] <= reach]
        at = within[-1] if within else resting[0]
        return (GOAL if at == goal_node else at), float(cost[node])
