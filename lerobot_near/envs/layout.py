"""The state layout of OGBench's manipulation envs: a name for every observation dim, and the goal dims.

Every state-based manipulation env of OGBench builds its observation the same way
(``compute_observation`` in ``ogbench/manipspace/envs/{cube,scene,puzzle}_env.py``): the arm's 19 proprio
dims, then one block per cube, then one per button, then (scene) the drawer and the window. The counts are
attributes of the env (``_num_cubes``, ``_num_buttons``, ``_num_button_states``), so the names below are
read from a built env rather than written out per env, and checked against its observation width.

Goal dims: OGBench's goals are full observations whose arm pose is random (the env draws a random arm pose
when it builds the goal), and its success tests read only the objects: cube positions, button states, the
drawer and window positions (``_compute_successes``). ``object_goal_dims`` picks those dims by name, so a
planner can clamp what the task asks for and leave the rest free.
"""

from __future__ import annotations

import re

import numpy as np
import torch

_UR5E_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
PROPRIO_NAMES: tuple[str, ...] = (
    *(f"joint_pos.{j}" for j in _UR5E_JOINTS),
    *(f"joint_vel.{j}" for j in _UR5E_JOINTS),
    *(f"effector_pos.{a}" for a in "xyz"),  # (p - (0.425, 0, 0)) * 10
    "effector_yaw.cos",
    "effector_yaw.sin",
    "gripper_opening",  # 0 = open, 3 = closed
    "gripper_contact",
)
# Normalised deltas in [-1, 1]: x/y/z (x0.05 m), yaw (x0.3 rad), gripper closedness (x1).
ACTION_NAMES: tuple[str, ...] = ("delta_x", "delta_y", "delta_z", "delta_yaw", "delta_gripper")

# The groups a success test reads: cube positions, button states (one-hot), drawer and window positions.
OBJECT_GOAL_GROUP = re.compile(r"^(cube(_\d+)?_pos|button_\d+_state|drawer_pos|window_pos)$")
OBJECTS = "objects"  # the goal group name that means "every group OBJECT_GOAL_GROUP matches"


def _cube_names(prefix: str) -> list[str]:
    return [
        *(f"{prefix}_pos.{a}" for a in "xyz"),
        *(f"{prefix}_quat.{a}" for a in "wxyz"),
        f"{prefix}_yaw.cos",
        f"{prefix}_yaw.sin",
    ]


def state_names_of(env) -> list[str]:
    """One name per observation dim of an OGBench manipulation env (``env.unwrapped`` is read).

    Cubes are ``cube_pos.*`` when the env has one (cube-single, scene) and ``cube_<i>_pos.*`` otherwise;
    button ``i`` has ``button_<i>_state.<k>`` (one-hot over its states), ``button_<i>_pos``, ``_vel``.
    """
    u = env.unwrapped
    names = list(PROPRIO_NAMES)
    num_cubes = int(getattr(u, "_num_cubes", 0))
    for i in range(num_cubes):
        names += _cube_names("cube" if num_cubes == 1 else f"cube_{i}")
    for i in range(int(getattr(u, "_num_buttons", 0))):
        names += [f"button_{i}_state.{k}" for k in range(int(u._num_button_states))]
        names += [f"button_{i}_pos", f"button_{i}_vel"]
    if hasattr(u, "_drawer_center"):  # scene: drawer and window slide joints
        names += ["drawer_pos", "drawer_vel", "window_pos", "window_vel"]
    width = int(env.observation_space.shape[0])
    if len(names) != width:
        raise RuntimeError(
            f"{type(u).__name__}: named {len(names)} state dims but the env observes {width}; OGBench's "
            "observation layout changed, update lerobot_near/envs/layout.py."
        )
    return names


def group_of(name: str) -> str:
    """``cube_0_pos.x`` -> ``cube_0_pos``; a name without a dot is its own group."""
    return name.split(".")[0]


def dims_of_groups(
    state_names: list[str] | tuple[str, ...], groups: list[str] | tuple[str, ...]
) -> list[int]:
    """Indices of the dims in ``groups`` (``objects``: every object group a success test reads).

    Raises KeyError naming the groups that exist when one of ``groups`` matches nothing.
    """
    available = list(dict.fromkeys(group_of(n) for n in state_names))
    dims: set[int] = set()
    for group in groups:
        if group == OBJECTS:
            picked = [i for i, n in enumerate(state_names) if OBJECT_GOAL_GROUP.match(group_of(n))]
        else:
            picked = [i for i, n in enumerate(state_names) if group_of(n) == group]
        if not picked:
            raise KeyError(
                f"no state dim belongs to group {group!r}; the groups are {available} (or {OBJECTS!r})"
            )
        dims.update(picked)
    return sorted(dims)


def object_goal_dims(state_names: list[str] | tuple[str, ...]) -> list[int]:
    """The dims an OGBench success test reads (see the module docstring)."""
    return dims_of_groups(state_names, [OBJECTS])


# OGBench's success radii (``_compute_successes``: 0.04 m for a cube, the drawer and the window; a button's
# state must match) in observation units: ``compute_observation`` scales positions from metres, cubes x10, the
# drawer x18, the window x15. Those scalers are locals of that method, so they are written here;
# tests/test_success_radii.py checks these radii against OGBench's own success test on a built env. A one-hot
# button state differs by sqrt(2) or 0.
_SUCCESS_RADII: tuple[tuple[re.Pattern, float], ...] = (
    (re.compile(r"^cube(_\d+)?_pos$"), 0.04 * 10),
    (re.compile(r"^drawer_pos$"), 0.04 * 18),
    (re.compile(r"^window_pos$"), 0.04 * 15),
    (re.compile(r"^button_\d+_state$"), 0.5),
)


def success_radius(group: str) -> float:
    """The Euclidean distance (observation units) within which OGBench counts ``group`` as at its goal."""
    for pattern, radius in _SUCCESS_RADII:
        if pattern.match(group):
            return radius
    raise KeyError(
        f"{group!r} is not a group OGBench's success tests read (cube, button state, drawer, window)"
    )


def distances_in_radii(a, b, groups: list[tuple[str, list[int]]]):
    """(N, G): how far each object group of states ``a`` (N, D) is from ``b`` (N, D), in units of its success
    radius (> 1: OGBench would not count it as at ``b``). numpy arrays or torch tensors."""
    columns = [((a[:, d] - b[:, d]) ** 2).sum(1) ** 0.5 / success_radius(g) for g, d in groups]
    return np.stack(columns, axis=1) if isinstance(a, np.ndarray) else torch.stack(columns, dim=1)


def goal_object_groups(
    state_names: list[str] | tuple[str, ...], groups: list[str] | tuple[str, ...]
) -> list[tuple[str, list[int]]]:
    """``groups`` split into single objects, each with its dims (``objects`` expands to every object group a
    success test reads), in state order."""
    expanded: list[str] = []
    for group in groups:
        if group == OBJECTS:
            expanded += [
                g for g in dict.fromkeys(group_of(n) for n in state_names) if OBJECT_GOAL_GROUP.match(g)
            ]
        else:
            expanded.append(group)
    expanded = list(dict.fromkeys(expanded))
    named = [(g, dims_of_groups(state_names, [g])) for g in expanded]
    return sorted(named, key=lambda item: item[1][0])
