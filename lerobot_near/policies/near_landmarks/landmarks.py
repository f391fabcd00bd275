"""Subgoals among landmark frames of the training data, chosen by the learned distance (temporal_distance.py).

HIQL's choice, with NEaR as the low level: from a state s the candidates are the landmarks (dataset frames
at rest, full states) within the reach, d(s, w) <= ``reach``, and, so that a state far from every landmark
still has some, its ``neighbors`` nearest ones, which pay the steps they lie beyond the reach. The subgoal is
the candidate nearest the goal by the object-goal distance d(w, g), if it is nearer than the state itself by
``min_gain`` steps; otherwise, or once the goal is within reach, NEaR is handed the goal.

A Dijkstra over landmark edges of short learned hops was measured first and dropped: its edges left most
held-out pairs without a path (benchmarks/reports/cpu-1h/far_goal.md, section 10; its code is at 9bacee4).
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


class StallGate:
    """When to hand NEaR a landmark at all, per env of a batch (``landmark_patience_calls`` > 0).

    NEaR plans toward the goal itself while its cost-to-go d(s, g) keeps making new lows (by ``min_gain``);
    after ``patience`` calls without one, a landmark is chosen (``choose_subgoal``) and held until NEaR is
    within ``arrival`` steps of it or ``hold`` calls have passed; then the goal is handed again. So a goal
    NEaR's own window reaches is not detoured, and a held subgoal is a stop, not a direction that moves on at
    every call.
    """

    def __init__(self, batch: int, patience: int, hold: int, arrival: float, min_gain: float):
        self.patience, self.hold, self.arrival, self.min_gain = patience, hold, arrival, min_gain
        self.best = np.full(batch, np.inf)  # the lowest d(s, g) since the goal was last handed
        self.stale = np.zeros(batch, dtype=np.int64)  # calls since that low
        self.held = np.full(batch, THE_GOAL, dtype=np.int64)  # the landmark held, per env
        self.held_for = np.zeros(batch, dtype=np.int64)  # calls it has been held, this one included

    def update(self, direct: np.ndarray, to_held: np.ndarray) -> np.ndarray:
        """One call's d(s, g) (``direct``) and d(s, w) to the held landmark (``to_held``, any value where
        none is held) -> the rows that have stalled and need a landmark chosen. Rows whose landmark is
        reached or held long enough get the goal back and start their patience from the present d(s, g)."""
        holding = self.held != THE_GOAL
        done = holding & ((to_held <= self.arrival) | (self.held_for >= self.hold))
        self.held[done] = THE_GOAL
        self.best[done], self.stale[done] = direct[done], 0
        free = self.held == THE_GOAL
        better = free & ~done & (direct <= self.best - self.min_gain)
        self.best[better], self.stale[better] = direct[better], 0
        self.stale[free & ~done & ~better] += 1
        return free & (self.stale >= self.patience)

    def assign(self, rows: np.ndarray, chosen: np.ndarray) -> np.ndarray:
        """Hold the landmarks ``chosen`` for ``rows`` (``THE_GOAL`` where none was nearer the goal: its
        patience starts again) -> every row's subgoal for this call."""
        self.held[rows], self.stale[rows], self.held_for[rows] = chosen, 0, 0
        self.held_for[self.held != THE_GOAL] += 1
        return self.held.copy()
