"""Subgoals among landmark frames of the training data, chosen by the learned distance (temporal_distance.py).

HIQL's choice, with NEaR as the low level: from a state s the candidates are the landmarks (dataset frames
at rest, full states) within the reach, d(s, w) <= ``reach``, and, so that a state far from every landmark
still has some, its ``neighbors`` nearest ones, which pay the steps they lie beyond the reach. The subgoal is
the candidate nearest the goal by the object-goal distance d(w, g), if it is nearer than the state itself by
``min_gain`` steps; otherwise, or once the goal is within reach, NEaR is handed the goal.

A Dijkstra over landmark edges of short learned hops was measured first and dropped: its edges left most
held-out pairs without a path (benchmarks/reports/cpu-1h/far_goal.md, section 10; its code is at 9bacee4). So
was a gate that handed the goal itself until d(s, g) stalled, then held a landmark until reached (section 11;
its code is at 48a1315).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

THE_GOAL = -1  # choose_subgoal's answer when NEaR is handed the goal itself


def resting_frames(memory, goal_dims: list[int], still: Tensor, frames: int) -> Tensor:
    """(N,) bool: the frames whose goal dims stay within ``still`` (per dim) of theirs for the next ``frames``
    frames of their episode: objects at rest, not carried. The data holds a cube in the gripper in about half
    its frames; as a subgoal such a frame asks NEaR to stop with a cube in mid-air."""
    objects = memory.states[:, goal_dims]
    index = torch.arange(len(objects))
    rest = index + frames < memory.episode_end
    for k in range(1, frames + 1):
        later = objects[torch.minimum(index + k, memory.episode_end - 1)]
        rest &= ((later - objects).abs() <= still).all(dim=1)
    return rest


def pick_landmarks(states: Tensor, count: int, seed: int = 0, among: Tensor | None = None) -> Tensor:
    """``count`` frame indices drawn uniformly over the frames (or over those ``among`` marks), without
    replacement, sorted."""
    g = torch.Generator().manual_seed(seed)
    pool = torch.arange(len(states)) if among is None else torch.nonzero(among)[:, 0]
    count = min(count, len(pool))
    return pool[torch.randperm(len(pool), generator=g)[:count]].sort().values


def choose_subgoal(
    from_state: np.ndarray,
    to_goal: np.ndarray,
    direct: float,
    reach: float,
    neighbors: int,
    min_gain: float,
) -> int:
    """The landmark NEaR is handed (its index), or ``THE_GOAL``. ``from_state``: d(s, w) and ``to_goal``:
    d(w, g) of every landmark (N,); ``direct``: d(s, g)."""
    if direct <= reach or len(from_state) == 0:
        return THE_GOAL
    nearest = np.argpartition(from_state, min(neighbors, len(from_state)) - 1)[:neighbors]
    candidates = np.union1d(nearest, np.flatnonzero(from_state <= reach))
    score = to_goal[candidates] + np.maximum(from_state[candidates] - reach, 0.0)
    best = int(candidates[np.argmin(score)])
    return best if to_goal[best] + min_gain <= direct else THE_GOAL
