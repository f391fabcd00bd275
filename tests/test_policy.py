"""NEaRPolicy: training signal, trained-model refinement, checkpoints, inference errors, plugin discovery."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import make_tiny_policy, tiny_config, train
from lerobot.utils.constants import OBS_STATE

from lerobot_near.core.errors import ConfigError
from lerobot_near.core.processor import feature_normalizer
from lerobot_near.core.state_memory import StateMemory
from lerobot_near.policies.near.energy import boundary_mask
from lerobot_near.policies.near.modeling_near import NEaRPolicy


@pytest.fixture(scope="module")
def trained(tiny_dataset):
    ds, _ = tiny_dataset
    policy, pre, post = make_tiny_policy(ds)
    losses = train(policy, pre, ds, steps=150)
    return policy, pre, post, losses


@pytest.mark.slow
def test_plugin_is_discovered_in_a_fresh_process():
    code = (
        "import sys\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "from lerobot.configs import PreTrainedConfig\n"
        "assert 'lerobot_near' not in sys.modules\n"
        "register_third_party_plugins()\n"
        "assert 'near' in PreTrainedConfig.get_known_choices(), PreTrainedConfig.get_known_choices()\n"
        "from lerobot.policies.factory import get_policy_class\n"
        "print(get_policy_class('near').__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("NEaRPolicy")


def test_memory_matches_the_dataset_frames(tiny_dataset):
    ds, episodes = tiny_dataset
    memory = StateMemory.from_dataset_meta(ds.meta)
    assert torch.equal(memory.states, torch.as_tensor(np.concatenate(episodes)))
    item = ds[130]  # episode 1, frame 10
    assert torch.equal(memory.states[130], item["observation.state"])
    # windows never leave the frame's episode
    window = memory.gather(torch.tensor([119, 120]), torch.tensor([-2, 0, 5]))
    assert torch.equal(window[0, 2], memory.states[119]) and torch.equal(window[1, 0], memory.states[120])


def test_training_loss_falls(trained):
    *_, losses = trained
    first, last = np.mean(losses[:10]), np.mean(losses[-10:])
    assert last < 0.6 * first, (first, last)


def test_train_refine_warmup_trains_with_one_step_then_T_and_a_checkpoint_keeps_the_count(
    tiny_dataset, tmp_path
):
    """--policy.train_refine_warmup_steps=1: step 0 computes exactly the T = 1 loss, step 1 the T = 2 loss."""
    ds, _ = tiny_dataset
    torch.manual_seed(0)
    policy, pre, _ = make_tiny_policy(ds, num_train_refine_steps=2, train_refine_warmup_steps=1)
    weights = policy.state_dict()
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=16))))

    def loss_of(p):
        torch.manual_seed(1)
        loss, logs = p.train().forward(batch)
        return loss, logs

    references = {}
    for t in (1, 2):
        ref, *_ = make_tiny_policy(ds, num_train_refine_steps=t)
        ref.load_state_dict(weights, strict=False)
        references[t] = loss_of(ref)[0]
    assert not torch.allclose(references[1], references[2])  # T changes the loss at all
    loss, logs = loss_of(policy)
    assert logs["refine_steps"] == 1
    torch.testing.assert_close(loss, references[1], rtol=0, atol=0)
    policy.update()  # what lerobot-train calls after the optimizer step
    loss, logs = loss_of(policy)
    assert logs["refine_steps"] == 2
    torch.testing.assert_close(loss, references[2], rtol=0, atol=0)

    policy.save_pretrained(tmp_path / "ckpt")  # resume reloads this: the schedule goes on where it was
    reloaded = NEaRPolicy.from_pretrained(tmp_path / "ckpt")
    assert int(reloaded.optimizer_updates) == 1 and reloaded.train_refine_steps == 2
    with pytest.raises(ConfigError, match="train_refine_warmup_steps must be >= 0"):
        tiny_config(train_refine_warmup_steps=-1)


def test_refinement_step_lowers_energy_of_trained_model_on_held_out_data(
    trained, held_out_episodes, tiny_dataset
):
    policy, *_ = trained
    ds, _ = tiny_dataset
    cfg = policy.config
    normalize = feature_normalizer(
        ds.meta.stats, OBS_STATE, cfg.normalization_mapping["STATE"], cfg.state_std_floor
    )
    memory = StateMemory.from_episodes(held_out_episodes)
    torch.manual_seed(0)
    index = torch.randint(0, len(memory), (256,))
    index = index[memory.steps_to_episode_end(index) >= cfg.drop_n_last_frames]
    target = normalize(memory.gather(index, policy.token_offsets))
    goal_index = torch.randint(cfg.prefix_length + 1, cfg.horizon, (len(index),))
    free, types = boundary_mask(goal_index, cfg.horizon, cfg.state_dim, cfg.prefix_length)
    noisy = torch.where(free, 0.7 * target + 0.7 * torch.randn_like(target), target)
    with torch.no_grad():
        before = policy.energy(noisy, free, types)
    from lerobot_near.policies.near.energy import refine

    steps = refine(policy.energy, noisy, target, free, types, policy.step_size, 1, create_graph=False)
    after_states = steps[0].states
    with torch.no_grad():
        after = policy.energy(after_states, free, types)
        err_before = (noisy - target)[free].abs().mean()
        err_after = (after_states - target)[free].abs().mean()
    assert (after < before).float().mean() > 0.9
    assert err_after < err_before  # and the step moves toward the held-out data


def _obs(seed=0, batch=2, dim=28):
    g = torch.Generator().manual_seed(seed)
    return {
        "observation.state": torch.randn(batch, dim, generator=g),
        "observation.goal": torch.randn(batch, dim, generator=g),
    }


def _rollout_actions(policy, pre, post, n=5, seed=7):
    policy.reset()
    torch.manual_seed(seed)
    with torch.inference_mode():  # as lerobot-eval calls it
        return torch.stack([post(policy.select_action(pre(_obs(i)))) for i in range(n)])


def test_save_load_round_trip_gives_identical_actions(trained, tmp_path):
    from lerobot.policies.factory import make_pre_post_processors

    policy, pre, post, _ = trained
    policy.save_pretrained(tmp_path)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    assert {"config.json", "model.safetensors"} <= {p.name for p in tmp_path.iterdir()}
    loaded = NEaRPolicy.from_pretrained(tmp_path)
    cfg = loaded.config
    cfg.pretrained_path = tmp_path
    pre2, post2 = make_pre_post_processors(cfg, pretrained_path=str(tmp_path))
    expected = _rollout_actions(policy, pre, post)
    actual = _rollout_actions(loaded, pre2, post2)
    assert torch.equal(expected, actual)
    assert not torch.equal(expected[0], expected[1])  # actions do depend on the inputs
    # plans were made every K steps and logged for the figures
    assert [e["step"] for e in loaded.plan_log] == [0, 2, 4]
    assert loaded.plan_log[0]["energies"].shape == (2, len(cfg.planning_goal_indices), 1)


@pytest.mark.parametrize(
    "overrides, expected",
    [
        # tokens every 2 steps, K = 4: token 1 (2 then 1 step away), then token 2
        (dict(n_action_steps=4), [(1, 2), (1, 1), (2, 2), (2, 1)]),
        # K = 3: token 1, then token 2 (2 steps away), then a replan
        (dict(n_action_steps=3), [(1, 2), (1, 1), (2, 2)]),
    ],
)
def test_actions_head_for_the_next_planned_token_between_replans(tiny_dataset, overrides, expected):
    """Eq. 13 between plans: each step acts toward the next planned token, with its remaining distance."""
    ds, _ = tiny_dataset
    policy, pre, _ = make_tiny_policy(ds, **overrides)
    cfg = policy.config
    assert policy.token_offsets.tolist() == cfg.token_offsets == [0, 2, 4, 6, 8, 10]
    assert cfg.drop_n_last_frames == cfg.token_offsets[-1]
    calls = []
    acting = policy._acting_modules()[1]
    original = acting.forward

    def record(state, target, fraction):
        calls.append((target.clone(), fraction.clone()))
        return original(state, target, fraction)

    acting.forward = record
    policy.reset()
    with torch.inference_mode():
        for i in range(len(expected)):
            policy.select_action(pre(_obs(i)))
        first_plan = policy._plan
        policy.select_action(pre(_obs(len(expected))))
    assert [e["step"] for e in policy.plan_log] == [0, len(expected)]  # a fresh plan exactly every K steps
    for (target, fraction), (token, gap) in zip(calls[: len(expected)], expected, strict=True):
        assert torch.equal(target, first_plan.trajectory[:, token])
        assert torch.allclose(fraction, torch.full_like(fraction, gap / cfg.state_stride))


def test_select_action_without_goal_names_the_fix(trained):
    policy, pre, *_ = trained
    policy.reset()
    obs = _obs()
    del obs["observation.goal"]
    with pytest.raises(ValueError, match="observation.goal.*--env.type=ogbench"):
        policy.select_action(pre(obs))


def test_state_size_mismatch_is_a_clear_error(trained):
    policy, pre, *_ = trained
    with pytest.raises(ValueError, match="30 dims.*trained on 28-dim"):
        pre(_obs(dim=30))
    policy.reset()
    with pytest.raises(ValueError, match=r"shape \(B, 28\)"):
        policy.select_action(_obs(dim=30))


def test_nan_inputs_are_rejected(trained):
    policy, pre, *_ = trained
    obs = _obs()
    obs["observation.goal"][0, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN or inf"):
        pre(obs)  # checked once, in the preprocessor (lerobot-train and lerobot-eval always run it)


def test_forward_without_dataset_explains_how_to_build_the_policy(tiny_dataset):
    ds, _ = tiny_dataset
    cfg = tiny_config()
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = dataset_to_policy_features(ds.meta.features)
    cfg.input_features = {"observation.state": features["observation.state"]}
    cfg.output_features = {"action": features["action"]}
    policy = NEaRPolicy(cfg)
    with pytest.raises(RuntimeError, match="dataset_meta=ds.meta"):
        policy.forward(
            {"observation.state": torch.zeros(2, 28), "action": torch.zeros(2, 5), "index": torch.zeros(2)}
        )


@pytest.mark.parametrize(
    "bad, message",
    [
        (dict(horizon=2), "horizon >= prefix_length"),
        (dict(candidate_goal_indices=[0, 3]), "candidate_goal_indices"),
        (dict(energy_head="mlp"), "energy_head"),
        (dict(energy_grad="jit"), "energy_grad must be one of"),
        (dict(refine_step_size=0.0), "refine_step_size and min_refine_step_size must be > 0"),
        (dict(min_refine_step_size=-1.0), "must be > 0"),
        (dict(ema_decay=1.0), r"ema_decay must be in \[0, 1\)"),
        (dict(dropout=1.0), r"dropout must be in \[0, 1\)"),
        (dict(n_action_steps=500), "longer than the plan"),  # tiny: 5 tokens x stride 2 = 10 env steps
        (dict(n_heads=3), "divisible by n_heads"),
        (dict(train_goal_index_range=(4, 2)), "train_goal_index_range"),
        (dict(warm_start_alpha=1.0), r"warm_start_alpha must be in \(0, 1\)"),
        (dict(warm_start_alpha=0.5, n_action_steps=3), "n_action_steps a multiple of state_stride=2"),
        (dict(warm_start_alpha=0.5, warm_start_goal_offsets=[]), "at least one goal index offset"),
    ],
)
def test_config_rejects_bad_knobs(bad, message):
    with pytest.raises(ConfigError, match=message):
        tiny_config(**bad)
    # draccus would swallow its message (lerobot_near/errors.py)
    assert not issubclass(ConfigError, ValueError)


@pytest.mark.slow
def test_lerobot_cli_shows_why_a_config_is_rejected(tmp_path):
    """LeRobot's own commands end with the plugin's reason, not draccus's "Couldn't instantiate"."""
    bin_dir = Path(sys.executable).parent
    runs = {
        "NEaR needs horizon >= prefix_length + 2": [
            str(bin_dir / "lerobot-train"),
            "--policy.type=near",
            "--policy.horizon=1",
            "--dataset.repo_id=x/y",
        ],
        "task_ids [9] must be a non-empty subset": [
            str(bin_dir / "lerobot-eval"),
            "--policy.type=near",
            "--env.type=ogbench",
            "--env.task_ids=[9]",
        ],
    }
    for reason, cmd in runs.items():
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
        assert proc.returncode != 0
        assert reason in "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-3:]), proc.stderr[-2000:]


def test_memory_states_match_the_preprocessor_and_the_goal_step_survives_fine_tuning(
    trained, tiny_dataset, tmp_path
):
    """What the policy gathers from memory must be normalized exactly as the preprocessor normalizes
    batch states, also after a reload with the overrides lerobot-train applies when fine-tuning."""
    from lerobot.policies.factory import make_pre_post_processors

    policy, pre, post, _ = trained
    ds, _ = tiny_dataset
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    cfg = policy.config
    overrides = {
        "device_processor": {"device": "cpu"},
        "normalizer_processor": {
            "features": {**cfg.input_features, **cfg.output_features},
            "norm_map": cfg.normalization_mapping,
            "stats": ds.meta.stats,
        },
    }
    post_overrides = {
        "unnormalizer_processor": {
            "features": cfg.output_features,
            "norm_map": cfg.normalization_mapping,
            "stats": ds.meta.stats,
        }
    }
    pre2, _ = make_pre_post_processors(
        cfg,
        pretrained_path=str(tmp_path),
        preprocessor_overrides=overrides,
        postprocessor_overrides=post_overrides,
    )
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=32, shuffle=True)))
    for p in (pre, pre2):
        out = p(batch)
        torch.testing.assert_close(
            out["observation.state"], policy.memory.states[batch["index"]], rtol=0, atol=1e-5
        )
        state = batch["observation.state"]
        both = p({"observation.state": state.clone(), "observation.goal": state.clone()})
        assert torch.equal(both["observation.goal"], both["observation.state"])
        assert not torch.allclose(both["observation.goal"], state)  # the goal was normalized at all


def test_ema_update_moves_toward_live_weights_and_is_used_for_acting(tiny_dataset):
    ds, _ = tiny_dataset
    policy, *_ = make_tiny_policy(ds)
    ema_before = [p.clone() for p in policy.ema["energy"].parameters()]
    with torch.no_grad():
        for p in policy.energy.parameters():
            p.add_(1.0)
    assert policy._acting_modules()[0] is policy.energy  # no update yet: act with the live weights
    policy.update()
    for before, live, ema in zip(
        ema_before, policy.energy.parameters(), policy.ema["energy"].parameters(), strict=True
    ):
        torch.testing.assert_close(ema, 0.1 * before + 0.9 * live)  # first decay: min(0.999, 1/10)
    assert policy._acting_modules()[0] is policy.ema["energy"]
    assert all(not p.requires_grad for p in policy.ema.parameters())
    optimised = {id(p) for g in policy.get_optim_params() for p in g["params"]}
    assert not optimised & {id(p) for p in policy.ema.parameters()}


def test_an_ema_checkpoint_acts_with_its_live_weights_when_asked(tiny_dataset, tmp_path):
    """``--policy.act_with_ema=false`` on a saved EMA checkpoint, as lerobot-eval passes it: the live
    weights act."""
    from lerobot.configs.policies import PreTrainedConfig

    ds, _ = tiny_dataset
    policy, *_ = make_tiny_policy(ds)
    policy.update()
    with torch.no_grad():
        for p in policy.energy.parameters():
            p.add_(1.0)  # the live weights move on, the average stays behind
    policy.save_pretrained(tmp_path)
    live = [p.clone() for p in policy.energy.parameters()]
    for act_with_ema, expected in ((True, policy.ema["energy"]), (False, policy.energy)):
        cfg = PreTrainedConfig.from_pretrained(
            tmp_path, cli_overrides=[f"--act_with_ema={str(act_with_ema).lower()}"]
        )
        loaded = NEaRPolicy.from_pretrained(tmp_path, config=cfg)
        acting = list(loaded._acting_modules()[0].parameters())
        for got, want in zip(acting, expected.parameters(), strict=True):
            torch.testing.assert_close(got, want)
    assert not torch.allclose(live[0], list(policy.ema["energy"].parameters())[0])


def test_held_out_errors_separate_planner_and_inverse_model(trained, tiny_dataset, tmp_path):
    """lerobot-near-diagnose --n_episodes=0 --val_dataset_root=...: training must raise both R^2.

    Measured on the training episodes: a 150-step model of 8 synthetic episodes does not generalise, and what
    is tested here is the measurement (a real val split is what the benchmark passes).
    """
    from lerobot_near.tools.diagnostics import DiagnoseConfig, run_diagnostics
    from lerobot_near.tools.held_out import held_out_errors

    ds, _ = tiny_dataset
    val = ds
    policy, pre, post, _ = trained
    torch.manual_seed(0)
    untrained, untrained_pre, _ = make_tiny_policy(ds)
    before = held_out_errors(untrained.eval(), untrained_pre, str(val.root), n_samples=512)
    after = held_out_errors(policy, pre, str(val.root), n_samples=512)
    assert sorted(after["inverse_dynamics_r2"]) == ["1", "2"]  # j = 1 and the stride (2)
    assert all(len(v) == 5 for v in after["inverse_dynamics_r2"].values())
    r2_before, r2_after = (errors["inverse_dynamics_r2_mean"]["2"] for errors in (before, after))
    assert r2_after > r2_before + 0.2, (before, after)
    plan_before, plan_after = before["plan_next_token_r2"], after["plan_next_token_r2"]
    assert set(plan_after) == {"effector_xyz", "gripper", "cube_xyz", "objects", "all_varying_dims"}
    assert plan_after["all_varying_dims"] > plan_before["all_varying_dims"] + 0.2, (plan_before, plan_after)

    ckpt = tmp_path / "ckpt"
    policy.save_pretrained(ckpt)
    pre.save_pretrained(ckpt)
    post.save_pretrained(ckpt)
    result = run_diagnostics(
        DiagnoseConfig(
            policy_path=str(ckpt),
            n_episodes=0,
            val_dataset_root=str(val.root),
            output_dir=str(tmp_path / "diag"),
        )
    )
    saved = json.loads((tmp_path / "diag" / "held_out.json").read_text())
    assert saved == result["held_out"]
    for j, r2 in after["inverse_dynamics_r2_mean"].items():  # 2048 samples there, 512 here
        assert abs(saved["inverse_dynamics_r2_mean"][j] - r2) < 0.02


def test_actions_stay_float32_under_bf16_autocast(trained):
    """lerobot-eval runs select_action under torch.autocast with --policy.use_amp=true; its rollout calls
    .numpy() on the action, which has no bfloat16."""
    policy, pre, post, _ = trained
    policy.reset()
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        actions = [policy.select_action(pre(_obs(i))) for i in range(3)]  # a plan, then follow steps
        chunk = policy.predict_action_chunk(pre(_obs(5)))
    assert all(a.dtype == torch.float32 for a in actions) and chunk.dtype == torch.float32
    post(actions[-1]).numpy()


def test_episodes_shorter_than_the_window_are_named_at_training_start(tiny_dataset, caplog):
    ds, _ = tiny_dataset  # 120-frame episodes
    with pytest.raises(
        ValueError, match=r"spans 121 frames.*all 8.*longest has 120 frames.*--policy.horizon"
    ):
        make_tiny_policy(ds, horizon=16, state_stride=8, n_action_steps=8)
    # a window that fits every episode: nothing said
    with caplog.at_level("WARNING"):
        make_tiny_policy(ds, horizon=16, state_stride=7, n_action_steps=7)  # 15 x 7 + 1 = 106 frames
    assert "shorter" not in caplog.text


def test_weights_that_do_not_match_the_config_never_load_silently(trained, tmp_path):
    from lerobot_near.core.errors import CheckpointError

    policy, *_ = trained
    policy.save_pretrained(tmp_path / "near")
    other = make_tiny_policy_like(policy, dim_model=16, n_heads=2)  # another architecture's weights
    other.save_pretrained(tmp_path / "other")
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    (mixed / "config.json").write_text((tmp_path / "near" / "config.json").read_text())
    (mixed / "model.safetensors").write_bytes((tmp_path / "other" / "model.safetensors").read_bytes())
    with pytest.raises(CheckpointError, match=r"mixed/model.safetensors does not fit the near policy"):
        NEaRPolicy.from_pretrained(mixed)
    # weights of a policy without EMA in a folder whose config says use_ema: missing keys, named
    no_ema = make_tiny_policy_like(policy, use_ema=False)
    no_ema.save_pretrained(tmp_path / "no_ema")
    (mixed / "model.safetensors").write_bytes((tmp_path / "no_ema" / "model.safetensors").read_bytes())
    with pytest.raises(CheckpointError, match=r"missing keys: ema\."):
        NEaRPolicy.from_pretrained(mixed)
    data = (tmp_path / "near" / "model.safetensors").read_bytes()
    (mixed / "model.safetensors").write_bytes(data[: len(data) // 2])  # a truncated download
    with pytest.raises(CheckpointError, match=r"model.safetensors cannot be read.*damaged or incomplete"):
        NEaRPolicy.from_pretrained(mixed)


def make_tiny_policy_like(policy, **overrides) -> NEaRPolicy:
    cfg = tiny_config(**overrides)
    cfg.input_features, cfg.output_features = policy.config.input_features, policy.config.output_features
    return NEaRPolicy(cfg)


def test_diagnose_reports_a_bad_checkpoint_in_one_line(tmp_path, monkeypatch, capsys):
    from lerobot_near.tools import diagnostics

    for bad in (str(tmp_path / "missing"), "nobody/no-such-repo"):
        monkeypatch.setattr(sys, "argv", ["lerobot-near-diagnose", f"--policy_path={bad}", "--n_episodes=0"])
        with pytest.raises(SystemExit) as exit_info:
            diagnostics.main()
        err = capsys.readouterr().err.strip()
        assert exit_info.value.code == 1 and len(err.splitlines()) == 1, err
        assert (
            err.startswith("error: cannot load a near checkpoint from") and "pretrained_model folder" in err
        )


def test_warm_started_replanning_moves_the_previous_plan_on(tiny_dataset, monkeypatch):
    """With warm_start_alpha, every plan after an episode's first starts from the previous one moved on by
    the K / stride tokens elapsed, and refines the goal indices around its choice (moved on too, kept in
    range); a reset or predict_action_chunk plans from noise again."""
    import lerobot_near.policies.near.modeling_near as modeling

    ds, _ = tiny_dataset
    policy, pre, _ = make_tiny_policy(
        ds, warm_start_alpha=0.5, warm_start_goal_offsets=[-1, 0, 1], n_action_steps=2
    )
    calls, plans = [], []
    original = modeling.plan

    def recording(*args):
        calls.append(args)
        plans.append(original(*args))
        return plans[-1]

    monkeypatch.setattr(modeling, "plan", recording)
    obs = pre(_obs())
    policy.reset()
    with torch.inference_mode():
        for _ in range(3):
            policy.select_action(obs)
    (_, _, _, goals0, *_, init0, _), (_, _, _, goals1, *_, init1, alpha1) = calls
    # the episode's first plan: from noise
    assert init0 is None and goals0 == policy.config.planning_goal_indices
    assert alpha1 == 0.5
    # moved on by one token (K = stride = 2), the last token repeated; the goal indices around the first
    # choice
    first = plans[0].trajectory
    assert torch.equal(init1, torch.cat([first[:, 1:], first[:, -1:]], dim=1))
    expected_goals = (plans[0].chosen_goal_index[:, None] - 1 + torch.tensor([-1, 0, 1])).clamp(2, 5)
    assert torch.equal(goals1, expected_goals)
    policy.predict_action_chunk(obs)
    assert calls[-1][-2] is None  # a chunk is planned from noise
    policy.reset()
    with torch.inference_mode():
        policy.select_action(obs)
    assert calls[-1][-2] is None
