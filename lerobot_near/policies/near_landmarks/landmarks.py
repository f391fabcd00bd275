"""A graph over landmark frames of the training data, its edges the learned distance (temporal_distance.py).

Landmarks are real dataset frames, full states. An edge i -> j joins two landmarks whose learned distance
d(w_i, w_j) (state goal: the arm counts) is at most ``edge_steps``, short enough for the regression to be
trusted; its weight is that distance. For a goal g (its goal dims), every landmark within ``edge_steps``
of it by the object-goal distance d(w, g) gets an edge to g, and Dijkstra from g over the reversed edges
gives each landmark its cost-to-go C(w). From a state s the subgoal is the landmark within the reach
(d(s, w) <= ``reach``) of lowest C(w): HIQL's choice of a subgoal a reach ahead, with the cost summed over
short, trusted hops instead of read off one long-range value.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from torch import Tensor

from lerobot_near.policies.near_landmarks.temporal_distance import TemporalDistance


def pick_landmarks(states: Tensor, count: int, seed: int = 0) -> Tensor:
    """``count`` frame indices drawn uniformly over the frames, without replacement, sorted."""
    g = torch.Generator().manual_seed(seed)
    count = min(count, len(states))
    return torch.randperm(len(states), generator=g)[:count].sort().values


def landmark_edges(distance: TemporalDistance, landmarks: Tensor, edge_steps: float) -> tuple[Tensor, Tensor]:
    """(E, 2) int32 edges i -> j (i != j) with d(w_i, w_j) <= edge_steps (state goals), and their (E,)
    steps."""
    with torch.no_grad():
        d = distance.pairwise(landmarks, landmarks, objects_only=False)
    d.fill_diagonal_(float("inf"))
    keep = d <= edge_steps
    edges = torch.nonzero(keep).to(torch.int32)
    return edges, d[keep].float()


class LandmarkGraph:
    """Dijkstra over the landmark graph, toward one goal at a time (the cost-to-go of a goal is cached)."""

    def __init__(self, num_landmarks: int, edges: np.ndarray, steps: np.ndarray):
        self.num_landmarks, self.num_edges = int(num_landmarks), len(edges)
        n = self.num_landmarks + 1  # the last node is the goal
        # reversed edges (j -> i) so one Dijkstra from the goal gives every landmark's cost to it
        self._reversed = csr_matrix(
            (np.maximum(steps, 1e-3), (edges[:, 1], edges[:, 0])), shape=(n, n), dtype=np.float64
        )
        self._cached_key: bytes | None = None
        self._cached_cost: np.ndarray | None = None

    def cost_to_goal(self, goal_steps: np.ndarray, edge_steps: float, key: bytes | None = None) -> np.ndarray:
        """(N,) cost of each landmark to the goal, from d(w, g) of every landmark (``goal_steps``, (N,))."""
        if key is not None and key == self._cached_key:
            return self._cached_cost
        n = self.num_landmarks
        near = np.flatnonzero(goal_steps <= edge_steps)
        to_goal = csr_matrix(
            (np.maximum(goal_steps[near], 1e-3), (np.full(len(near), n), near)), shape=(n + 1, n + 1)
        )
        cost = dijkstra(self._reversed + to_goal, directed=True, indices=n)[:n]
        self._cached_key, self._cached_cost = key, cost
        return cost


def choose_subgoal(
    from_state: np.ndarray, cost: np.ndarray, direct: float, reach: float, edge_steps: float
) -> tuple[int, float]:
    """The landmark (index) within ``reach`` of the state (``from_state``: d(s, w), (N,)) of lowest
    cost-to-go, and the state's cost-to-go (over its first hop of at most ``edge_steps``, or straight to the
    goal: ``direct`` = d(s, g)); -1 (the goal itself) when the goal is within reach, or when no landmark
    within reach has a path."""
    hop = np.where(from_state <= edge_steps, from_state, np.inf)
    best = min(direct if direct <= edge_steps else np.inf, float((hop + cost).min()) if len(hop) else np.inf)
    if direct <= reach:
        return -1, best
    within = np.flatnonzero(from_state <= reach)
    if len(within) == 0 or not np.isfinite(cost[within]).any():
        return -1, best
    return int(within[np.argmin(cost[within])]), best
