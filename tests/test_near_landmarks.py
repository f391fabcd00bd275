"""near_landmarks: the learned distance on data whose distances are known, the landmark chain to a goal no
window holds, the checkpoint alone, training over a fixed NEaR, and the refusals."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import (
    RAMP_DIMS,
    RAMP_SPEED,
    TINY_TRAIN_FLAGS,
    ramp_episode,
    tiny_near_settings,
    train,
    write_dataset,
)
from scipy.stats import spearmanr

from lerobot_near.core.errors import CheckpointError, ConfigError
from lerobot_near.core.state_memory import StateMemory
from lerobot_near.policies.near_landmarks.configuration_near_landmarks import NEaRLandmarksConfig
from lerobot_near.policies.near_landmarks.temporal_distance import (
    DistancePairs,
    TemporalDistance,
    distance_loss,
)

CUBE = [19, 20, 21]  # cube-single's cube position: the goal dims


def _held_out_ramp_pairs(n: int = 500, seed: int = 1):
    """Pairs of states of unseen ramp episodes and the true steps between them (1-149)."""
    rng = np.random.default_rng(seed)
    episodes = [ramp_episode(rng, 300)[0] for _ in range(5)]
    which, start, gap = rng.integers(0, 5, n), rng.integers(0, 150, n), rng.integers(1, 150, n)
    s = torch.as_tensor(np.stack([episodes[e][a] for e, a in zip(which, start, strict=True)]))
    g = torch.as_tensor(np.stack([episodes[e][a + b] for e, a, b in zip(which, start, gap, strict=True)]))
    return s, g, gap


def test_an_object_goal_counts_the_objects_rest_as_arrived():
    """The first frame within the radius of the goal's objects, not the goal frame itself, ends the count."""
    objects = np.concatenate([np.zeros(10), np.linspace(0, 1, 6)[1:], np.ones(15)])  # rest, move, rest
    states = np.zeros((30, 28), dtype=np.float32)
    states[:, CUBE[0]] = objects
    pairs = DistancePairs(StateMemory.from_episodes([states]), CUBE, torch.full((3,), 0.05), 100)
    arrival = pairs._first_arrival(torch.tensor([0, 2, 0, 12]), torch.tensor([25, 8, 14, 29]))
    assert arrival.tolist() == [14, 0, 14, 2]  # at 1.0 from frame 14 on; at 0 already at frame 2


def test_the_distance_learns_the_steps_of_data_whose_distances_are_known():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    memory = StateMemory.from_episodes([ramp_episode(rng, 300)[0] for _ in range(40)])
    model = TemporalDistance(28, CUBE, (128, 128), 300)
    pairs = DistancePairs(memory, CUBE, torch.full((3,), 0.02), 300, p_objects=0.0, p_random=0.0)
    _fit_distance(model, pairs)
    s, goal, steps = _held_out_ramp_pairs()
    with torch.no_grad():
        d = model(s, goal, objects_only=False).numpy()
    assert spearmanr(d, steps).statistic > 0.9
    assert np.median(np.abs(d - steps) / steps) < 0.25


def test_the_subgoal_is_the_candidate_nearest_the_goal_and_the_goal_once_it_is_near():
    from lerobot_near.policies.near_landmarks.landmarks import THE_GOAL, choose_subgoal

    from_state = np.array([10.0, 50.0, 300.0, 90.0, 120.0])
    to_goal = np.array([290.0, 250.0, 10.0, 240.0, 180.0])
    pick = dict(reach=60.0, neighbors=1, min_gain=10.0)
    assert choose_subgoal(from_state, to_goal, 300.0, **pick) == 1  # the one within reach nearest the goal
    # more neighbors: landmark 4 lies 60 steps beyond the reach, 180 + 60 < 250; landmark 2 240 beyond
    assert choose_subgoal(from_state, to_goal, 300.0, **{**pick, "neighbors": 5}) == 4
    assert choose_subgoal(from_state, to_goal, 255.0, **pick) == THE_GOAL  # 250 is not 10 steps nearer
    assert choose_subgoal(from_state, to_goal, 55.0, **pick) == THE_GOAL  # the goal is within reach


def test_landmarks_are_drawn_among_frames_whose_objects_rest():
    from lerobot_near.policies.near_landmarks.landmarks import pick_landmarks, resting_frames

    x = [0.0] * 11 + [0.25, 0.5, 0.75, 1.0] + [1.0] * 5  # at rest, carried over frames 11-14, at rest
    first = np.zeros((20, 3), dtype=np.float32)
    first[:, 1] = x
    second = np.full((5, 3), 2.0, dtype=np.float32)  # still throughout: only its last 3 frames lack a future
    memory = StateMemory.from_episodes([first, second])
    rest = resting_frames(memory, [1], torch.tensor([0.01]), frames=3)
    assert torch.nonzero(rest)[:, 0].tolist() == [*range(8), 14, 15, 16, 20, 21]
    picked = pick_landmarks(memory.states, 100, seed=0, among=rest)
    assert picked.tolist() == torch.nonzero(rest)[:, 0].tolist()  # all of them, sorted, none moving
    assert len(pick_landmarks(memory.states, 5, seed=0, among=rest)) == 5


def _config(**kw) -> NEaRLandmarksConfig:
    settings = dict(
        landmark_count=1000,
        landmark_neighbors=1,  # the ramps' landmarks lie a dozen steps apart: some are always within reach
        landmark_reach_steps=30.0,
        distance_hidden_dims=(128, 128),
        distance_batch_size=256,
        distance_max_steps=300,
        distance_goal_tolerance=[0.02] * 3,  # 4 ramp steps (a cube's success radius is 80)
    )
    settings.update(kw)
    return NEaRLandmarksConfig(**{**tiny_near_settings(), **settings})


@pytest.fixture(scope="module")
def ramp_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ramp") / "ramp"
    return write_dataset(root, n_episodes=40, length=300, seed=0, repo_id="local/ramp", episode=ramp_episode)[
        0
    ]


def _fit_distance(distance: TemporalDistance, pairs: DistancePairs, steps: int = 1500) -> None:
    torch.manual_seed(0)
    opt = torch.optim.Adam(distance.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    for _ in range(steps):
        loss = distance_loss(distance, pairs.sample(256, g)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()


@pytest.fixture(scope="module")
def landmarks_policy(ramp_dataset, tmp_path_factory):
    """A policy built on the ramps, its distance fitted on the policy's own training pairs, saved as a
    checkpoint folder (a joint step of NEaR and the distance through ``forward`` first)."""
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    cfg = _config()
    torch.manual_seed(0)  # the distance's init
    policy = make_policy(cfg, ds_meta=ramp_dataset.meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=ramp_dataset.meta.stats)
    losses = train(policy, pre, ramp_dataset, steps=2, batch_size=8)
    assert all(np.isfinite(losses))
    _fit_distance(policy.distance, policy._pairs)
    policy._forget_goals()
    policy.eval()
    folder = tmp_path_factory.mktemp("ckpt") / "near_landmarks"
    policy.save_pretrained(folder)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    return policy, ramp_dataset.meta.stats, folder


def _true_steps(policy, stats, a: torch.Tensor, b: torch.Tensor) -> float:
    """Steps between two normalized ramp states: their plane distance in observation units over the speed."""
    std = torch.as_tensor(stats["observation.state"]["std"]) + policy.config.state_std_floor
    return float(((a - b)[0, RAMP_DIMS[2:]] * std[RAMP_DIMS[2:]]).norm() / RAMP_SPEED)


def test_a_landmark_chain_reaches_a_goal_that_no_window_holds(landmarks_policy):
    """A controller that reaches whatever landmark it is handed gets to a goal far beyond the reach."""
    policy, stats, _ = landmarks_policy
    memory, reach = policy.memory, policy.config.landmark_reach_steps
    state, goal = memory.states[:1].clone(), memory.states[299:300].clone()  # one episode's two ends
    assert _true_steps(policy, stats, state, goal) > 8 * reach
    costs, hops = [], 0
    for _ in range(60):
        target, info = policy.planning_goal(state, goal)
        landmark = int(info["subgoal_landmark"][0])
        costs.append(float(info["cost_to_go"][0]))
        if landmark < 0:
            break
        chosen = policy.landmark_states[landmark : landmark + 1]
        assert torch.equal(target[:, CUBE], chosen[:, CUBE])  # a real frame's objects, the rest the goal's
        assert torch.equal(target[:, 12:14], goal[:, 12:14])
        assert _true_steps(policy, stats, state, chosen) <= 1.5 * reach  # within reach
        state, hops = chosen.clone(), hops + 1
    assert landmark < 0 and hops >= 5
    assert _true_steps(policy, stats, state, goal) <= 1.5 * reach  # handed the goal once it is near
    assert costs[-1] < costs[0] / 4 and all(b < a + 10 for a, b in zip(costs, costs[1:], strict=False))


def test_save_load_plans_from_the_checkpoint_alone(landmarks_policy):
    from lerobot.policies.factory import get_policy_class

    policy, _, folder = landmarks_policy
    loaded = get_policy_class("near_landmarks").from_pretrained(folder).eval()
    assert loaded.memory is None and loaded.config.landmarks_built.num_landmarks == 1000
    assert torch.equal(loaded.landmark_states, policy.landmark_states)
    state, goal = policy.memory.states[:3].clone(), policy.memory.states[299:302].clone()
    target, info = policy.planning_goal(state, goal)
    target_loaded, info_loaded = loaded.planning_goal(state, goal)
    assert torch.equal(target, target_loaded)
    assert torch.equal(info["subgoal_landmark"], info_loaded["subgoal_landmark"])
    loaded.reset()
    action = loaded.select_action({"observation.state": state, "observation.goal": goal})
    assert action.shape == (3, 5) and torch.isfinite(action).all()


def test_training_over_a_fixed_near_trains_only_the_distance(landmarks_policy, ramp_dataset):
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    source, _, folder = landmarks_policy
    cfg = _config(near_weights_path=str(folder))
    policy = make_policy(cfg, ds_meta=ramp_dataset.meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=ramp_dataset.meta.stats)
    for name, tensor in source.state_dict().items():
        if name.startswith(("energy.", "inverse_dynamics.", "log_step_size")):
            assert torch.equal(policy.state_dict()[name], tensor), name
    before = [p.clone() for p in policy.distance.parameters()]
    train(policy, pre, ramp_dataset, steps=3, batch_size=8)
    assert all(torch.equal(a, source.energy.state_dict()[k]) for k, a in policy.energy.state_dict().items())
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.distance.parameters(), strict=True))
    _, logs = policy.forward(pre(next(iter(torch.utils.data.DataLoader(ramp_dataset, batch_size=4)))))
    assert set(logs) == {"distance_loss"}


def test_a_fixed_near_of_other_settings_or_data_is_refused_naming_the_fix(
    landmarks_policy, ramp_dataset, tiny_dataset
):
    from lerobot.policies.factory import make_policy

    folder = landmarks_policy[2]
    with pytest.raises(ConfigError, match=r"--policy\.dim_model=32"):
        make_policy(_config(near_weights_path=str(folder), dim_model=16), ds_meta=ramp_dataset.meta)
    sine, _ = tiny_dataset  # the same state names, other data
    with pytest.raises(ConfigError, match="is not the dataset"):
        make_policy(_config(near_weights_path=str(folder)), ds_meta=sine.meta)
    with pytest.raises(CheckpointError, match="no model.safetensors"):
        make_policy(_config(near_weights_path=str(folder.parent)), ds_meta=ramp_dataset.meta)


def test_a_policy_without_landmarks_constructs_and_refuses_to_plan_naming_lerobot_train():
    from lerobot.policies.factory import get_policy_class

    cfg = _config(goal_dims=CUBE, distance_goal_tolerance=[0.4] * 3)
    cfg.input_features, cfg.output_features = _features()
    policy = get_policy_class("near_landmarks")(cfg)
    state = torch.zeros(1, 28)
    with pytest.raises(ConfigError, match="lerobot-train --policy.type=near_landmarks"):
        policy.planning_goal(state, state)


def _features():
    from lerobot.configs.types import FeatureType, PolicyFeature

    return (
        {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(28,))},
        {"action": PolicyFeature(type=FeatureType.ACTION, shape=(5,))},
    )


def test_lerobot_train_trains_the_layer_over_a_fixed_near(landmarks_policy, ramp_dataset, tmp_path):
    from lerobot.policies.factory import get_policy_class
    from safetensors.torch import load_file

    source, _, folder = landmarks_policy
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    run = subprocess.run(
        [
            str(Path(sys.executable).parent / "lerobot-train"),
            "--policy.type=near_landmarks",
            f"--policy.near_weights_path={folder}",
            "--policy.device=cpu",
            *TINY_TRAIN_FLAGS,
            "--policy.n_layers=2",
            "--policy.inverse_dynamics_hidden_dims=[64,64]",
            "--policy.n_action_steps=2",
            "--policy.landmark_count=50",
            "--policy.push_to_hub=false",
            "--dataset.repo_id=local/ramp",
            f"--dataset.root={ramp_dataset.root}",
            "--steps=2",
            "--batch_size=8",
            "--num_workers=0",
            "--save_freq=2",
            "--wandb.enable=false",
            f"--output_dir={tmp_path / 'train'}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    saved = tmp_path / "train" / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((saved / "config.json").read_text())
    assert config["type"] == "near_landmarks" and config["landmarks_built"]["num_landmarks"] == 50
    weights, before = load_file(saved / "model.safetensors"), source.state_dict()
    assert all(torch.equal(weights[k], before[k]) for k in before if k.startswith("energy."))
    assert not torch.equal(weights["distance.net.0.weight"], before["distance.net.0.weight"])
    loaded = get_policy_class("near_landmarks").from_pretrained(saved)
    state = source.memory.states[:2].clone()
    target, _ = loaded.planning_goal(state, source.memory.states[299:301].clone())
    assert target.shape == state.shape
