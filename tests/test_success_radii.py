"""OGBench's success radii in observation units (envs/layout.py), object by object, against OGBench's own
success test: the far-goal graph grids each goal dim by them (policies/near_graph)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from lerobot_near.envs.layout import goal_object_groups, success_radius
from lerobot_near.envs.names import resolve_task
from lerobot_near.envs.ogbench import describe, make_ogbench


@pytest.mark.parametrize("env", ["cube-double-v0", "scene-v0"])
def test_object_groups_and_radii_agree_with_ogbench_success_test(env):
    """Objects moved just inside and just outside 0.04 m of their targets: our per-group test in observation
    units says what OGBench's ``_compute_successes`` says, object by object."""
    spec = describe(env)
    groups = goal_object_groups(spec.state_names, ["objects"])
    assert sorted(d for _, dims in groups for d in dims) == sorted(spec.goal_dims)
    ogbench_env = make_ogbench(resolve_task(env))
    try:
        _, info = ogbench_env.reset(options={"task_id": 2})
        u = ogbench_env.unwrapped
        goal = np.asarray(info["goal"])
        inside, outside = 0.038, 0.042
        for i in range(u._num_cubes):
            target = u._data.mocap_pos[u._cube_target_mocap_ids[i]]
            shift = inside if i % 2 == 0 else outside
            u._data.joint(f"object_joint_{i}").qpos[:3] = target + np.array([shift, 0, 0])
        if hasattr(u, "_drawer_center"):
            u._data.joint("drawer_slide").qpos[0] = u._target_drawer_pos + inside
            u._data.joint("window_slide").qpos[0] = u._target_window_pos + outside
        mujoco.mj_forward(u._model, u._data)
        ob = np.asarray(u.compute_observation())
        ours = [bool(np.linalg.norm(ob[dims] - goal[dims]) <= success_radius(name)) for name, dims in groups]
        theirs = u._compute_successes()
        if hasattr(u, "_drawer_center"):
            cubes, buttons, drawer, window = theirs
            theirs = [*cubes, *buttons, drawer, window]
        assert ours == [bool(s) for s in theirs]
        assert True in ours and False in ours  # both sides of a radius were exercised
    finally:
        ogbench_env.close()
