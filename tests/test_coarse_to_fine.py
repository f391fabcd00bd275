"""Coarse-to-fine planning (NEaRConfig.coarse_stride): training windows of both levels, the waypoint hand-over,
checkpoints and the config's errors."""

from __future__ import annotations

import pytest
import torch
from helpers import make_tiny_policy, tiny_config, train

from lerobot_near.core.errors import ConfigError
from lerobot_near.core.state_memory import StateMemory
from lerobot_near.policies.near.energy import TOKEN_TYPES
from lerobot_near.policies.near.modeling_near import NEaRPolicy

# tiny: horizon 6, fine tokens every 2 env steps (0..10); coarse tokens every 4 (0..20); waypoint = coarse token 2,
# 8 steps ahead = fine token 4
COARSE = dict(coarse_stride=4, goal_dims=[0, 1, 2])


def _obs(batch: int = 2, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"observation.state": torch.randn(batch, 28, generator=g), "observation.goal": torch.randn(batch, 28, generator=g)}


@pytest.fixture(scope="module")
def coarse_trained(tiny_dataset):
    ds, _ = tiny_dataset
    policy, pre, post = make_tiny_policy(ds, **COARSE)
    losses = train(policy, pre, ds, steps=60)
    return policy, pre, post, losses


def test_respread_moves_frames_to_those_with_room_for_the_longer_window():
    memory = StateMemory.from_episodes([torch.zeros(100, 1).numpy(), torch.zeros(50, 1).numpy()])
    # the first episode's 90 frames with >= 10 after them, spread over the 60 frames with >= 40 after them
    index = torch.arange(0, 90)
    moved = memory.respread(index, 10, 40)
    assert moved.min() == 0 and moved.max() == 59 and torch.all(moved[1:] >= moved[:-1])
    assert len(moved.unique()) == 60  # every frame with room is reachable
    # the second episode has no frame with 60 after it: its first frame, never another episode's
    assert torch.equal(memory.respread(torch.tensor([100, 120, 139]), 10, 60), torch.tensor([100, 100, 100]))


def test_training_draws_coarse_windows_inside_their_episode_and_whole_state_goals(tiny_dataset):
    ds, _ = tiny_dataset
    policy, *_ = make_tiny_policy(ds, **COARSE, coarse_batch_fraction=0.5, waypoint_goal_prob=0.5)
    memory, cfg = policy.memory, policy.config
    torch.manual_seed(0)
    index = torch.randint(0, len(memory), (4000,))
    index = index[memory.steps_to_episode_end(index) >= cfg.drop_n_last_frames]  # what LeRobot's sampler gives
    level, start, offsets, goal_dims = policy._training_windows(memory, index)
    coarse = level.bool()
    assert 0.45 < coarse.float().mean() < 0.55
    assert torch.equal(offsets[coarse][0], torch.tensor(cfg.coarse_token_offsets))
    assert torch.equal(offsets[~coarse][0], torch.tensor(cfg.token_offsets))
    assert torch.equal(start[~coarse], index[~coarse])
    # a coarse window spans 20 steps of one episode, never clamped at its end
    assert torch.all(memory.steps_to_episode_end(start[coarse]) >= cfg.coarse_token_offsets[-1])
    assert torch.all(memory.episode_start[start] == memory.episode_start[index])
    # the env's goals fix the object dims; about half the fine windows fix every dim (a waypoint), no coarse one
    whole = goal_dims.all(dim=1)
    assert not whole[coarse].any() and 0.4 < whole[~coarse].float().mean() < 0.6
    assert torch.equal(goal_dims[~whole][0], policy.goal_dim_mask)
    # and the coarse windows carry the coarse level's token types
    batch = {"observation.state": memory.states[index[:64]], "action": torch.zeros(64, 5), "index": index[:64]}
    torch.manual_seed(1)
    captured = {}
    original = policy.energy.forward

    def record(states, free, token_types):
        captured["types"] = token_types
        return original(states, free, token_types)

    policy.energy.forward = record
    policy.forward(batch)
    assert (captured["types"] >= TOKEN_TYPES).any() and (captured["types"] < TOKEN_TYPES).any()


def test_a_far_goal_is_reached_through_the_coarse_plans_waypoint(coarse_trained):
    """The coarse plan picks when the goal is reached: beyond the fine window (20 steps > 10) the fine plan holds the
    coarse plan's waypoint (every dim) at the fine token of its env time; within it, the env's goal."""
    policy, pre, *_ = coarse_trained
    cfg = policy.config
    obs = pre(_obs())
    for candidates, far in (([5], True), ([2], False)):  # coarse token 5 = 20 steps ahead, 2 = 8 steps
        cfg.candidate_goal_indices = candidates
        policy.reset()
        with torch.inference_mode():
            policy.select_action(obs)
        plan_, log = policy._plan, policy.plan_log[0]
        assert bool(plan_.via_waypoint.all()) is far and torch.equal(log["via_waypoint"], plan_.via_waypoint)
        if far:
            waypoint = plan_.coarse.trajectory[:, cfg.waypoint_index]
            assert torch.equal(plan_.trajectory[:, cfg.waypoint_fine_index], waypoint)
            assert torch.equal(plan_.chosen_goal_index, torch.full((2,), cfg.waypoint_fine_index))
        else:
            goal = obs["observation.goal"]
            at_goal = plan_.trajectory[torch.arange(2), plan_.chosen_goal_index]
            assert torch.equal(at_goal[:, :3], goal[:, :3]) and not torch.equal(at_goal, goal)
    cfg.candidate_goal_indices = None


def test_coarse_to_fine_trains_and_its_checkpoint_acts_the_same(coarse_trained, tmp_path):
    policy, pre, _, losses = coarse_trained
    assert sum(losses[-10:]) < 0.7 * sum(losses[:10])
    coarse_rows = policy.energy.token_type.weight.grad
    assert policy.energy.token_type.num_embeddings == 2 * TOKEN_TYPES and coarse_rows is not None
    assert coarse_rows[TOKEN_TYPES:].abs().sum() > 0  # the coarse level is trained
    policy.save_pretrained(tmp_path)
    loaded = NEaRPolicy.from_pretrained(tmp_path)
    assert loaded.config.coarse_stride == 4
    obs = pre(_obs(seed=3))
    actions = []
    for p in (policy, loaded):
        p.reset()
        torch.manual_seed(0)
        with torch.inference_mode():
            actions.append(torch.stack([p.select_action(obs) for _ in range(3)]))
    assert torch.equal(actions[0], actions[1])


def test_held_out_errors_measure_the_waypoint(coarse_trained, tiny_dataset):
    """lerobot-near-diagnose's held-out table gains the coarse plan's waypoint, which training must improve."""
    from lerobot_near.policies.near.held_out import held_out_errors

    ds, _ = tiny_dataset
    policy, pre, *_ = coarse_trained
    torch.manual_seed(0)
    untrained, untrained_pre, _ = make_tiny_policy(ds, **COARSE)
    before = held_out_errors(untrained.eval(), untrained_pre, str(ds.root), n_samples=512)["plan_waypoint_r2"]
    after = held_out_errors(policy, pre, str(ds.root), n_samples=512)["plan_waypoint_r2"]
    assert set(after) == {"effector_xyz", "gripper", "cube_xyz", "objects", "all_varying_dims"}
    assert after["all_varying_dims"] > before["all_varying_dims"] + 0.2, (before, after)


@pytest.mark.parametrize(
    "bad, message",
    [
        (dict(coarse_stride=2), "must be longer than state_stride=2"),
        (dict(coarse_stride=3, waypoint_index=1), r"3 env steps ahead .* must fall on a fine token .*\[4, 6, 8, 10\]"),
        (dict(coarse_stride=4, waypoint_index=3), "coarse token 3, 12 env steps ahead"),
        (dict(coarse_stride=4, prefix_length=2), "needs prefix_length=1"),
        (dict(coarse_stride=4, coarse_batch_fraction=1.0), r"coarse_batch_fraction must be in \(0, 1\)"),
        (dict(coarse_stride=4, waypoint_goal_prob=1.5), r"waypoint_goal_prob must be in \[0, 1\]"),
    ],
)
def test_config_rejects_a_coarse_level_that_cannot_hand_over(bad, message):
    with pytest.raises(ConfigError, match=message):
        tiny_config(**bad)
