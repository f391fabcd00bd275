"""How often NEaR reaches the subgoals a far-goal layer hands it, read off one rollout's ``plan_log``."""

from __future__ import annotations


def count_reached(calls: list[dict], row: int, key: str, at) -> tuple[int, int]:
    """(subgoals handed, subgoals reached) for one rollout row: each new subgoal (``call[key][row]``; < 0 is
    the goal itself) counts as reached when ``at(later_call, subgoal)`` holds at a later call."""
    handed = reached = 0
    for i, call in enumerate(calls):
        sub = int(call[key][row])
        if sub < 0 or (i > 0 and int(calls[i - 1][key][row]) == sub):
            continue  # the goal itself, or the same subgoal as the call before
        handed += 1
        reached += any(at(later, sub) for later in calls[i + 1 :])
    return handed, reached


def subgoal_reach(plan_log: list[dict], row: int, n_calls: int, cells=None) -> tuple[int, int]:
    """near_graph, over the first ``n_calls`` calls: a subgoal is reached when a later call starts in its
    node, or, given the graph's ``cells``, in a node at most one cell away on every goal dim (about a success
    radius: what OGBench's test would call there)."""

    def at(call: dict, sub: int) -> bool:
        node = int(call["node"][row])
        return node == sub or (cells is not None and int(abs(cells[node] - cells[sub]).max()) <= 1)

    return count_reached(plan_log[:n_calls], row, "subgoal_node", at)


def landmark_reach(plan_log: list[dict], row: int, n_calls: int, landmarks, tolerance) -> tuple[int, int]:
    """near_landmarks: a subgoal is reached when a later call starts with every goal dim within its arrival
    radius (``tolerance``, normalized) of the landmark's (``landmarks``: their goal dims, normalized)."""

    def at(call: dict, sub: int) -> bool:
        return bool(((call["objects"][row] - landmarks[sub]).abs() <= tolerance).all())

    return count_reached(plan_log[:n_calls], row, "subgoal_landmark", at)
