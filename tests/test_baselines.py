"""GCBC and GCIQL as LeRobot policies: registration, relabelling statistics, training steps, save/load and
one closed-loop episode on OGBench's cube-single env each."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.utils.constants import ACTION, OBS_STATE

import lerobot_near.policies  # noqa: F401  (registers gcbc / gciql)
from lerobot_near.core.constants import OBS_GOAL
from lerobot_near.core.errors import ConfigError
from lerobot_near.core.state_memory import StateMemory
from lerobot_near.policies.baselines_common.goal_relabeling import (
    GoalMix,
    GoalRelabeler,
    goal_reward_and_mask,
)
from lerobot_near.policies.gcbc.configuration_gcbc import GCBCConfig
from lerobot_near.policies.gciql.configuration_gciql import GCIQLConfig

STATE_DIM, ACTION_DIM = 28, 5
SMALL = dict(actor_hidden_dims=(64, 64), device="cpu")


def _within_3_sigma(count: int, n: int, p: float, slack: float = 0.0) -> bool:
    return abs(count / n - p) <= 3 * math.sqrt(p * (1 - p) / n) + slack


# --- Helpers (the dataset is conftest's session-wide `tiny_dataset`) ----------------------------------------
def _make(policy_cls_cfg, dataset, **overrides):
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    if policy_cls_cfg is GCIQLConfig:
        overrides.setdefault("value_hidden_dims", (64, 64))
    cfg = policy_cls_cfg(**SMALL, **overrides)
    policy = make_policy(cfg, ds_meta=dataset.meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=dataset.meta.stats)
    return cfg, policy, pre, post


def _policy_features(meta):
    """(input_features, output_features) as make_policy fills them."""
    from lerobot.configs import FeatureType
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = dataset_to_policy_features(meta.features)
    outputs = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    return {k: f for k, f in features.items() if k not in outputs}, outputs


def _batches(dataset, batch_size=16):
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=0)
    while True:
        yield from loader


# --- Registration -------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_registration_in_fresh_process():
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "register_third_party_plugins()\n"
        "from lerobot.configs import PreTrainedConfig\n"
        "from lerobot.policies.factory import get_policy_class\n"
        "for name in ('gcbc', 'gciql'):\n"
        "    cfg_cls = PreTrainedConfig.get_choice_class(name)\n"
        "    print(name, cfg_cls.__name__, get_policy_class(name).__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "gcbc GCBCConfig GCBCPolicy" in out.stdout
    assert "gciql GCIQLConfig GCIQLPolicy" in out.stdout


def test_config_defaults_follow_ogbench():
    cfg = GCIQLConfig()
    assert (cfg.discount, cfg.expectile, cfg.tau, cfg.optimizer_lr) == (0.99, 0.9, 0.005, 3e-4)
    assert cfg.value_goal_mix == GoalMix(0.2, 0.5, 0.3, True)
    assert cfg.actor_goal_mix == GoalMix(0.0, 1.0, 0.0, False) == GCBCConfig().actor_goal_mix
    assert cfg.actor_loss == "ddpgbc" and cfg.gc_negative and cfg.const_std
    assert cfg.value_hidden_dims == cfg.actor_hidden_dims == (512, 512, 512)
    assert cfg.alpha == 0.3  # the agent's default; the cube-single configs set OGBench's per-dataset values:
    root = Path(__file__).parents[1] / "configs"
    alphas = {
        k: json.loads((root / f"gciql_cube_single_{k}.json").read_text())["policy"]["alpha"]
        for k in ("play", "noisy")
    }
    assert alphas == {"play": 1.0, "noisy": 0.03}
    with pytest.raises(ConfigError, match="alpha must be >= 0"):
        GCIQLConfig(alpha=-1.0)
    with pytest.raises(ConfigError, match="sum to 1"):
        GCIQLConfig(value_p_curgoal=0.5)
    assert PreTrainedConfig.get_choice_class("gcbc") is GCBCConfig


# --- Relabelling --------------------------------------------------------------------------------------------
def _toy_memory(n_episodes: int, length: int) -> StateMemory:
    eps = [np.full((length, 1), e, dtype=np.float32) for e in range(n_episodes)]
    return StateMemory.from_episodes(eps)


def test_value_goal_ratios_current_future_random():
    torch.manual_seed(0)
    n_ep, length, n = 1000, 20, 10_000
    rel = GoalRelabeler(_toy_memory(n_ep, length), discount=0.99)
    # Frames 0..17 of each episode: never the final frame (18), so a future goal is always later.
    index = torch.randint(n_ep, (n,)) * length + torch.randint(length - 2, (n,))
    goal = rel.sample(index, GoalMix(0.2, 0.5, 0.3, True))
    same_ep = (goal // length) == (index // length)
    current = goal == index
    future = same_ep & (goal > index)
    # A random goal lands in the frame's own episode with probability ~1/n_ep: allowed as slack.
    slack = 0.3 / n_ep
    assert _within_3_sigma(int(current.sum()), n, 0.2, slack)
    assert _within_3_sigma(int(future.sum()), n, 0.5, slack)
    assert _within_3_sigma(int((~same_ep).sum()), n, 0.3 * (1 - 1 / n_ep), slack)
    # No goal is ever an episode's last frame (only a next state, as OGBench's invalid rows).
    assert not bool(((goal % length) == length - 1).any())


def test_future_goals_uniform_and_geometric():
    torch.manual_seed(1)
    n = 10_000
    # Uniform over [t + 1, final]: episode of 21 frames, t = 0, final = 19 -> offsets 1..19, mean 10.
    rel = GoalRelabeler(_toy_memory(1, 21), discount=0.99)
    off = rel.future_index(torch.zeros(n, dtype=torch.long), geom_sample=False)
    assert int(off.min()) == 1 and int(off.max()) == 19
    assert abs(off.float().mean().item() - 10.0) <= 3 * off.float().std().item() / math.sqrt(n)
    for k in range(2, 19):  # interior offsets each get 1/18 of the mass (the ends get half that)
        assert _within_3_sigma(int((off == k).sum()), n, 1 / 18)
    # Geometric with P(k) = 0.01 * 0.99^(k-1), k >= 1: far from the episode end, mean 100.
    rel = GoalRelabeler(_toy_memory(1, 100_000), discount=0.99)
    off = rel.future_index(torch.zeros(n, dtype=torch.long), geom_sample=True)
    assert int(off.min()) >= 1
    assert abs(off.float().mean().item() - 100.0) <= 3 * math.sqrt(0.99) / 0.01 / math.sqrt(n)
    assert _within_3_sigma(int((off == 1).sum()), n, 0.01)
    # Near the end they are clamped to the final frame (the one before the last).
    near_end = torch.full((n,), 100_000 - 5, dtype=torch.long)
    assert int(rel.future_index(near_end, geom_sample=True).max()) == 100_000 - 2


def test_rewards_and_masks_from_index_equality():
    rel = GoalRelabeler(_toy_memory(2, 10), discount=0.99)
    index = torch.tensor([0, 3, 8, 18])
    goal = rel.sample(index, GoalMix(1.0, 0.0, 0.0, False))
    reward, mask, success = goal_reward_and_mask(index, goal, gc_negative=True)
    assert (
        torch.equal(goal, index) and torch.equal(reward, torch.zeros(4)) and torch.equal(mask, torch.zeros(4))
    )
    # At the final frame a future goal is the frame itself: a success, as in OGBench.
    final = rel.future_index(torch.tensor([8, 18]), geom_sample=True)
    assert final.tolist() == [8, 18]
    reward, mask, _ = goal_reward_and_mask(torch.tensor([1, 2]), torch.tensor([1, 5]), gc_negative=True)
    assert reward.tolist() == [0.0, -1.0] and mask.tolist() == [0.0, 1.0]
    assert rel.next_index(torch.tensor([3, 9])).tolist() == [4, 9]
    # Identical *states* do not count: toy episodes have constant states, yet only index equality succeeds.
    _, _, success = goal_reward_and_mask(torch.tensor([0]), torch.tensor([1]), gc_negative=True)
    assert success.item() == 0.0


# --- Training -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("cfg_cls", [GCBCConfig, GCIQLConfig], ids=["gcbc", "gciql"])
def test_training_steps_and_checkpoint(cfg_cls, tiny_dataset, tmp_path):
    tiny_dataset, _ = tiny_dataset
    cfg, policy, pre, post = _make(cfg_cls, tiny_dataset)
    assert policy._training_goals is not None
    if cfg_cls is GCIQLConfig:  # the target critics start as an exact copy (OGBench)
        assert all(
            torch.equal(t, o)
            for t, o in zip(policy.target_critic.parameters(), policy.critic.parameters(), strict=False)
        )
    optim = cfg.get_optimizer_preset().build(policy.get_optim_params())
    batches = _batches(tiny_dataset)
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    policy.train()
    for _ in range(3):
        batch = pre(next(batches))
        loss, logs = policy.forward(batch)
        assert torch.isfinite(loss) and all(isinstance(v, float) for v in logs.values())
        optim.zero_grad()
        loss.backward()
        optim.step()
        if cfg_cls is GCIQLConfig:
            # Target critics move only by Polyak averaging after the step: target += tau * (critic - target).
            target, online = policy.target_critic.nets[0][0].weight, policy.critic.nets[0][0].weight
            expected = target + cfg.tau * (online - target)
            policy.update()
            assert torch.allclose(target, expected, atol=1e-7)
    after = policy.state_dict()
    assert not torch.equal(before["actor.mean_head.weight"], after["actor.mean_head.weight"])
    if cfg_cls is GCIQLConfig:
        assert not torch.equal(
            before["target_critic.nets.0.0.weight"], after["target_critic.nets.0.0.weight"]
        )
        assert not any(p.requires_grad for p in policy.target_critic.parameters())
        assert all(p.requires_grad for p in policy.get_optim_params())
    with torch.no_grad():  # LeRobot's held-out eval loss calls forward like this
        loss, _ = policy.forward(pre(next(batches)))
    assert torch.isfinite(loss)
    # Save / load: same actions, and the in-memory dataset states are not in the checkpoint.
    policy.save_pretrained(tmp_path)
    loaded = type(policy).from_pretrained(tmp_path)
    assert loaded._training_goals is None
    assert all(not k.startswith("_") for k in loaded.state_dict())
    obs = {OBS_STATE: torch.randn(4, STATE_DIM), OBS_GOAL: torch.randn(4, STATE_DIM)}
    policy.eval()
    a1, a2 = policy.select_action(pre(dict(obs))), loaded.select_action(pre(dict(obs)))
    assert a1.shape == (4, ACTION_DIM) and torch.allclose(a1, a2)
    assert post(a1).abs().max() <= 1.0 + 1e-5
    # lerobot-eval with --policy.use_amp=true; its rollout calls .numpy()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert policy.select_action(pre(dict(obs))).dtype == torch.float32
    with pytest.raises(ValueError, match="observation.goal"):
        policy.select_action({OBS_STATE: torch.randn(2, STATE_DIM)})
    with pytest.raises(RuntimeError, match="make_policy"):
        loaded.forward(pre(next(batches)))


@pytest.mark.parametrize("state_mode", ["IDENTITY", "MEAN_STD", "MIN_MAX"])
def test_gathered_goals_are_normalized_like_the_batch(state_mode, tiny_dataset):
    """A goal gathered from memory for frame i equals frame i's state after the preprocessor."""
    from lerobot.configs import NormalizationMode

    tiny_dataset, _ = tiny_dataset
    mapping = {"STATE": NormalizationMode[state_mode], "ACTION": NormalizationMode.MIN_MAX}
    _, policy, pre, _ = _make(GCBCConfig, tiny_dataset, normalization_mapping=mapping)
    batch = pre(next(_batches(tiny_dataset)))
    gathered = policy._training_goals.goal_states(batch["index"])
    assert torch.allclose(gathered, batch[OBS_STATE], atol=1e-5)
    raw = policy._training_goals.relabeler.states(batch["index"][:2])
    env_obs = pre({OBS_STATE: raw, OBS_GOAL: raw.clone()})  # at eval the env's goal takes the same transform
    assert torch.allclose(env_obs[OBS_GOAL], gathered[:2], atol=1e-5)


def test_memory_normalization_without_the_stats_names_the_missing_feature():
    """The shared normalizer of every memory-fed policy (NEaR's windows, the baselines' goals and frames):
    IDENTITY needs no stats; any other mode without the feature's stats is refused, naming it."""
    from lerobot.configs import NormalizationMode

    from lerobot_near.core.processor import feature_normalizer

    x = torch.randn(3, STATE_DIM)
    assert feature_normalizer(None, OBS_STATE, NormalizationMode.IDENTITY, 1e-8)(x) is x
    for stats in (None, {ACTION: {"min": [0.0], "max": [1.0]}}):
        with pytest.raises(ValueError, match="'observation.state' stats"):
            feature_normalizer(stats, OBS_STATE, NormalizationMode.MEAN_STD, 1e-8)


@pytest.mark.parametrize("action_mode", ["MIN_MAX", "MEAN_STD"])
def test_memory_fed_frames_match_the_loader(action_mode, tiny_dataset):
    """With batch_multiplier = k a step trains on k x the loader's frames; the frames drawn from memory are
    exactly what the loader + preprocessor give for the same index (MEAN_STD actions catch a missing
    normalization: MIN_MAX is near the identity on [-1, 1] actions), and never an episode's last frame."""
    from lerobot.configs import NormalizationMode

    tiny_dataset, _ = tiny_dataset
    mapping = {"STATE": NormalizationMode.MEAN_STD, "ACTION": NormalizationMode[action_mode]}
    _, policy, pre, _ = _make(GCBCConfig, tiny_dataset, normalization_mapping=mapping, batch_multiplier=3)
    goals = policy._training_goals
    torch.manual_seed(0)
    index, state, action = goals.draw_frames(4000)
    loader_view = pre(torch.utils.data.default_collate([tiny_dataset[int(i)] for i in index[:32]]))
    assert torch.equal(loader_view["index"].long(), index[:32])
    assert torch.allclose(state[:32], loader_view[OBS_STATE], atol=1e-5)
    assert torch.allclose(action[:32], loader_view[ACTION], atol=1e-5)
    memory = goals.relabeler.memory
    assert (index < memory.episode_end[index] - 1).all()  # every drawn frame has a successor
    assert len(torch.unique(index)) > 0.5 * len(goals.relabeler.valid_index)  # spread over the data

    batch = pre(next(_batches(tiny_dataset, batch_size=16)))
    frames = policy._training_frames(batch, goals)
    assert [len(x) for x in frames] == [48, 48, 48]
    assert torch.equal(frames[1][:16], batch[OBS_STATE])
    assert torch.equal(frames[0][:16], batch["index"].long())
    loss, _ = policy.forward(batch)
    assert loss.shape == ()
    with pytest.raises(ValueError, match="batch_multiplier=1"):  # per-sample losses would not match the batch
        policy.forward(batch, reduction="none")
    with pytest.raises(ConfigError, match="batch_multiplier must be an integer >= 1"):
        GCBCConfig(batch_multiplier=0)
    _, plain, _, _ = _make(GCIQLConfig, tiny_dataset)  # k = 1: no action copy, the loader's batch as it is
    assert plain._training_goals.actions is None
    assert plain.forward(batch, reduction="none")[0].shape == (16,)


def test_gciql_actor_loss_does_not_train_the_critic(tiny_dataset):
    tiny_dataset, _ = tiny_dataset
    _, policy, pre, _ = _make(GCIQLConfig, tiny_dataset)
    batch = pre(next(_batches(tiny_dataset)))
    state, action = batch[OBS_STATE], batch[ACTION]
    loss, _ = policy._actor_loss(state, state, action)
    loss.mean().backward()
    assert all(p.grad is None for p in policy.critic.parameters())
    assert policy.actor.mean_head.weight.grad is not None


# --- One eval episode each ----------------------------------------------------------------------------------
def _eval_one_episode_with_lerobot_eval(policy, cfg, pre, post) -> dict:
    """LeRobot's own eval loop on this package's `--env.type=ogbench` env, task 1, no video."""
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy

    from lerobot_near.envs import OGBenchEnvConfig

    env_cfg = OGBenchEnvConfig(task="cube-single-v0", task_ids=[1], render_goal=False)
    env = env_cfg.create_envs(n_envs=1)[env_cfg.suite][1]
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=cfg)
    try:
        info = eval_policy(env, policy, env_pre, env_post, pre, post, n_episodes=1, start_seed=0)
    finally:
        env.close()
    assert len(info["per_episode"]) == 1
    return info["aggregated"]


@pytest.mark.parametrize("cfg_cls", [GCBCConfig, GCIQLConfig], ids=["gcbc", "gciql"])
def test_one_eval_episode_on_cube_single(cfg_cls, tiny_dataset):
    """A full episode of cube-single task 1 through preprocessor -> select_action -> postprocessor."""
    tiny_dataset, _ = tiny_dataset
    cfg, policy, pre, post = _make(cfg_cls, tiny_dataset)
    policy.eval()
    actions = []
    select_action = policy.select_action

    def recording(batch, **kwargs):
        action = select_action(batch, **kwargs)
        actions.append(action.clone())
        return action

    policy.select_action = recording
    result = _eval_one_episode_with_lerobot_eval(policy, cfg, pre, post)
    # an untrained policy does not solve the task: the episode runs to OGBench's 200-step time limit, one
    # action per step, each one 5-dim and finite (normalized actions, un-normalized by the postprocessor
    # after)
    assert result["pc_success"] == 0.0
    assert len(actions) == 200 and all(a.shape == (1, 5) and torch.isfinite(a).all() for a in actions)
    assert not torch.equal(actions[0], actions[-1])  # it reacted to the changing state
