"""Object subgoals (NEaRConfig.object_subgoals): one object group per plan, the groups and their success radii per
env (checked against OGBench's own success test), the training goals, the choice among unfinished groups, the
checkpoint and the config's errors."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from helpers import make_tiny_policy, tiny_config, train

from lerobot_near.core.errors import ConfigError
from lerobot_near.envs.layout import goal_object_groups, success_radius
from lerobot_near.envs.names import resolve_task
from lerobot_near.envs.ogbench import describe, make_ogbench
from lerobot_near.policies.near.modeling_near import NEaRPolicy

# the tiny dataset has cube-single's dims; two made-up "objects": dims 0-2 and the cube's position
SUBGOALS = dict(
    object_subgoals=True, goal_dims=[0, 1, 2, 19, 20, 21], subgoal_dims=[[0, 1, 2], [19, 20, 21]], subgoal_radii=[0.1, 0.1]
)


@pytest.fixture(scope="module")
def subgoal_trained(tiny_dataset):
    ds, _ = tiny_dataset
    policy, pre, post = make_tiny_policy(ds, **SUBGOALS)
    train(policy, pre, ds, steps=40)
    return policy


def _state_and_goal(policy, finished: list[list[bool]], seed: int = 0):
    """Normalized states and goals whose group g is at its goal exactly where finished[row][g]."""
    g = torch.Generator().manual_seed(seed)
    state = torch.randn(len(finished), 28, generator=g)
    goal = state.clone()
    for row, flags in enumerate(finished):
        for group, done in enumerate(flags):
            if not done:
                goal[row, policy.config.subgoal_dims[group]] += 3.0
    return state, goal


@pytest.mark.parametrize("env", ["cube-double-v0", "scene-v0"])
def test_object_groups_and_radii_agree_with_ogbench_success_test(env):
    """Objects moved just inside and just outside 0.04 m of their targets: our per-group test in observation units
    says what OGBench's ``_compute_successes`` says, object by object."""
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
            u._data.joint(f"object_joint_{i}").qpos[:3] = target + np.array([inside if i % 2 == 0 else outside, 0, 0])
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


def test_config_resolves_one_group_per_object_from_the_dataset_names():
    names = list(describe("cube-double-v0").state_names)
    cfg = tiny_config(object_subgoals=True, goal_groups=["objects"])
    cfg.set_dataset_feature_metadata({"observation.state": {"names": names}})
    assert cfg.subgoal_dims == [[19, 20, 21], [28, 29, 30]] and cfg.subgoal_radii == [0.4, 0.4]
    assert cfg.goal_dims == [19, 20, 21, 28, 29, 30]
    bad = tiny_config(object_subgoals=True, goal_groups=["objects", "gripper_opening"])
    with pytest.raises(ConfigError, match="success radius"):
        bad.set_dataset_feature_metadata({"observation.state": {"names": names}})


def test_training_clamps_one_group_on_a_share_of_the_windows(tiny_dataset):
    ds, _ = tiny_dataset
    policy, *_ = make_tiny_policy(ds, **SUBGOALS, subgoal_prob=0.5)
    torch.manual_seed(0)
    index = torch.randint(0, len(policy.memory), (4000,))
    _, start, _, goal_dims = policy._training_windows(policy.memory, index)
    assert torch.equal(start, index)
    full = (goal_dims == policy.goal_dim_mask).all(dim=1)
    first = (goal_dims == policy.subgoal_masks[0]).all(dim=1)
    second = (goal_dims == policy.subgoal_masks[1]).all(dim=1)
    assert torch.all(full | first | second)
    assert 0.45 < full.float().mean() < 0.55 and 0.2 < first.float().mean() < 0.3 and 0.2 < second.float().mean() < 0.3
    loss, _ = policy.forward({"observation.state": policy.memory.states[index[:64]], "action": torch.zeros(64, 5),
                              "index": index[:64]})  # fmt: skip
    assert torch.isfinite(loss)


def test_each_row_plans_for_its_unfinished_groups(subgoal_trained):
    policy = subgoal_trained
    state, goal = _state_and_goal(policy, [[True, False], [False, True], [True, True]])
    assert torch.equal(policy.unfinished_groups(state, goal), torch.tensor([[False, True], [True, False], [False, False]]))
    policy.reset()
    torch.manual_seed(0)
    policy.select_action({"observation.state": state, "observation.goal": goal})
    entry = policy.plan_log[-1]
    assert entry["subgoal"].tolist() == [1, 0, -1]  # -1: nothing left, every goal dim
    trajectory, chosen = policy._plan.trajectory, policy._plan.chosen_goal_index
    for row, group in ((0, 1), (1, 0)):
        held, loose = policy.config.subgoal_dims[group], policy.config.subgoal_dims[1 - group]
        assert torch.equal(trajectory[row, chosen[row], held], goal[row, held])  # the open group is clamped
        assert not torch.equal(trajectory[row, chosen[row], loose], goal[row, loose])  # the other one is free


def test_with_two_unfinished_groups_the_lower_energy_plan_wins(subgoal_trained, monkeypatch):
    policy = subgoal_trained
    state, goal = _state_and_goal(policy, [[False, False]] * 4, seed=1)
    energies, original = [], policy._plan_level

    def record(*args, **kwargs):
        p = original(*args, **kwargs)
        energies.append(p.energies.flatten(1).amin(dim=1))
        return p

    monkeypatch.setattr(policy, "_plan_level", record)
    policy.reset()
    policy.select_action({"observation.state": state, "observation.goal": goal})
    assert len(energies) == 2
    assert policy.plan_log[-1]["subgoal"].tolist() == torch.stack(energies, dim=1).argmin(dim=1).tolist()


def test_the_checkpoint_keeps_the_groups_and_the_state_scale(subgoal_trained, tmp_path):
    policy = subgoal_trained
    assert torch.isfinite(policy.state_scale).all() and len(policy.config.subgoal_state_scale) == 28
    policy.save_pretrained(tmp_path)
    loaded = NEaRPolicy.from_pretrained(tmp_path)
    loaded.eval()
    assert torch.equal(loaded.state_scale, policy.state_scale) and loaded.config.subgoal_dims == policy.config.subgoal_dims
    state, goal = _state_and_goal(policy, [[True, False], [False, False]], seed=2)
    actions = []
    for p in (policy, loaded):
        p.reset()
        torch.manual_seed(3)
        actions.append(p.select_action({"observation.state": state, "observation.goal": goal}))
    torch.testing.assert_close(actions[0], actions[1])


def test_a_policy_without_the_datasets_scale_says_how_to_get_one():
    policy = NEaRPolicy(_features(tiny_config(**SUBGOALS)))  # no dataset: no stats
    with pytest.raises(RuntimeError, match="subgoal_state_scale"):
        policy.unfinished_groups(torch.zeros(1, 28), torch.zeros(1, 28))


def _features(cfg):
    from lerobot.configs.types import FeatureType, PolicyFeature

    cfg.input_features = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(28,))}
    cfg.output_features = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(5,))}
    return cfg


@pytest.mark.parametrize(
    "bad, message",
    [
        (dict(subgoal_prob=1.5), "subgoal_prob"),
        (dict(coarse_stride=4), "coarse_stride"),
        (dict(subgoal_radii=None), "one radius per group"),
        (dict(subgoal_dims=None, subgoal_radii=None, goal_dims=None), "goal_groups"),
    ],
)
def test_config_rejects_subgoals_it_cannot_plan(bad, message):
    with pytest.raises(ConfigError, match=message):
        tiny_config(**{**SUBGOALS, **bad})


def test_subgoal_dims_outside_the_goal_are_rejected_naming_both():
    cfg = _features(tiny_config(**{**SUBGOALS, "subgoal_dims": [[0, 1, 2], [22, 23]]}))
    with pytest.raises(ConfigError, match=r"dims \[22, 23\] are not"):
        cfg.validate_features()


@pytest.mark.parametrize("commit", [True, False])
def test_a_committed_policy_keeps_planning_for_its_unfinished_object(subgoal_trained, monkeypatch, commit):
    policy = subgoal_trained
    monkeypatch.setattr(policy.config, "subgoal_commit", commit)
    state, goal = _state_and_goal(policy, [[False, False]] * 3, seed=4)
    obs = {"observation.state": state, "observation.goal": goal}
    policy.reset()
    policy.select_action(obs)
    forced = torch.ones(3, dtype=torch.long)  # pretend the previous plan chose object 1 on every row
    policy._plan.subgoal = forced
    calls, original = [], policy._plan_level
    monkeypatch.setattr(policy, "_plan_level", lambda *a, **k: calls.append(1) or original(*a, **k))
    for _ in range(policy.config.n_action_steps):
        policy.select_action(obs)  # the last of these replans
    assert len(policy.plan_log) == 2
    if commit:  # one plan, for the object each row was on
        assert len(calls) == 1 and torch.equal(policy.plan_log[-1]["subgoal"], forced)
    else:  # both objects planned and compared again
        assert len(calls) == 2
