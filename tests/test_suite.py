"""OGBench's suite beyond cube-single: each env's facts, the collector's protocol per env, and the errors a
config or checkpoint of another env gets.

The facts are checked against OGBench itself where it has its own view of them (the oracle goal
representation, the success test, the gym registration), not against a copy of our own tables.
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks.datasets import config_name, env_id, split_dataset
from lerobot_near.core.errors import ConfigError
from lerobot_near.datasets import collect as collect_mod
from lerobot_near.datasets.collect import (
    CollectConfig,
    collect_dataset,
    is_healthy_scene_episode,
    p_stack_range,
)
from lerobot_near.datasets.convert import convert_npz_to_lerobot
from lerobot_near.datasets.npz_format import DatasetFormatError, NpzLayout, load_npz
from lerobot_near.envs.layout import dims_of_groups
from lerobot_near.envs.names import resolve_task
from lerobot_near.envs.ogbench import describe, make_ogbench

SUITE_ENVS = ("cube-double-v0", "scene-v0", "puzzle-3x3-v0")
EP_LEN = 60
ROOT = Path(__file__).resolve().parents[1]


# ---- one home for each env's facts ----------------------------------------------------------------------


@pytest.mark.parametrize("env", SUITE_ENVS)
def test_goal_dims_are_what_ogbench_oracle_goal_reads(env):
    """OGBench's oracle goal representation (the -oraclerep envs) holds exactly the objects; our goal dims
    must reproduce it from the full observation, so the planner clamps what the success test reads."""
    spec = describe(env)
    ogbench_env = make_ogbench(resolve_task(env))
    try:
        for task_id in (1, 4):
            ob, info = ogbench_env.reset(options={"task_id": task_id})
            oracle = ogbench_env.unwrapped.compute_oracle_observation()
            picked = np.asarray(ob)[list(spec.goal_dims)]
            names = [spec.state_names[i] for i in spec.goal_dims]
            # positions are scaled copies; button states are one-hot here and one int in the oracle form
            rebuilt, k = [], 0
            while k < len(names):
                if names[k].startswith("button_") and ".0" in names[k]:
                    rebuilt.append(float(np.argmax(picked[k : k + 2])))
                    k += 2
                else:
                    rebuilt.append(picked[k])
                    k += 1
            np.testing.assert_allclose(rebuilt, oracle, atol=1e-5)
            assert len(spec.state_names) == spec.obs_dim == np.shape(ob)[0] == np.shape(info["goal"])[0]
    finally:
        ogbench_env.close()


def test_eval_horizon_and_widths_come_from_ogbench():
    import gymnasium as gym

    for env in SUITE_ENVS:
        spec = describe(env)
        assert spec.max_episode_steps == gym.spec(env).max_episode_steps
        u = make_ogbench(resolve_task(env)).unwrapped
        assert (spec.qpos_dim, spec.qvel_dim) == (u._model.nq, u._model.nv)
        assert spec.num_buttons == getattr(u, "_num_buttons", 0)
    # the published horizons (OGBench's env registrations: max_episode_steps per env)
    assert [describe(e).max_episode_steps for e in SUITE_ENVS] == [500, 750, 500]


def test_benchmark_dataset_names_map_to_envs_and_configs():
    for name in ("cube-double-play", "scene-noisy", "puzzle-3x3-play", "play"):
        env, dataset_type = split_dataset(name)
        assert resolve_task(env_id(name)).env_id == f"{env}-v0"
        for method in ("near", "gciql"):
            if env == "cube-single" and method == "gciql":
                continue
            assert (ROOT / "configs" / f"{config_name(method, name)}.json").is_file(), (method, name)
    with pytest.raises(ValueError, match="unknown benchmark dataset"):
        split_dataset("cube-triple-play")


# ---- the collector's protocol, per env ------------------------------------------------------------------


@pytest.fixture(scope="module")
def suite_collected(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("suite")
    out = {}
    for env in ("cube-double", "scene", "puzzle-3x3"):
        for dataset_type in ("play", "noisy"):
            cfg = CollectConfig(
                env=env,
                dataset_type=dataset_type,
                save_path=str(tmp / f"{env}-{dataset_type}.npz"),
                num_episodes=2,
                num_val_episodes=1,
                episode_length=EP_LEN,
                num_workers=0,
            )
            out[env, dataset_type] = collect_dataset(cfg)
    return out


@pytest.mark.parametrize("env", ["cube-double", "scene", "puzzle-3x3"])
@pytest.mark.parametrize("dataset_type", ["play", "noisy"])
def test_collected_suite_npz_has_the_env_layout(suite_collected, env, dataset_type):
    report = suite_collected[env, dataset_type]
    spec = describe(f"{env}-v0")
    layout = NpzLayout.of_env(f"{env}-v0")
    arrays = load_npz(report["train_path"], layout)
    rows = 2 * EP_LEN
    assert arrays["observations"].shape == (rows, spec.obs_dim)
    assert arrays["qpos"].shape == (rows, spec.qpos_dim) and arrays["qvel"].shape == (rows, spec.qvel_dim)
    assert np.flatnonzero(arrays["terminals"]).tolist() == [EP_LEN - 1, 2 * EP_LEN - 1]
    assert np.abs(arrays["actions"]).max() <= 1.0
    if spec.num_buttons:  # button_states as OGBench stores it: int64, and the observation's one-hot agrees
        states = arrays["button_states"]
        assert states.dtype == np.int64 and states.shape == (rows, spec.num_buttons)
        for i in range(spec.num_buttons):
            one_hot = arrays["observations"][:, dims_of_groups(layout.state_names, [f"button_{i}_state"])]
            assert np.array_equal(one_hot.argmax(axis=1), states[:, i])
    else:
        assert "button_states" not in arrays
    # the subtask loop: the oracle finished subtasks and got new targets (a pick-and-place takes ~90 steps,
    # longer than these episodes: cube-double's loop is checked by the p_stack test)
    if env != "cube-double" and dataset_type == "play":  # the noisy oracles' subtasks take longer
        assert report["summary"]["train"]["segments_per_episode"] >= 1


def test_puzzle_buttons_change_and_the_gripper_stays_closed(suite_collected):
    layout = NpzLayout.of_env("puzzle-3x3-v0")
    for dataset_type in ("play", "noisy"):
        arrays = load_npz(suite_collected["puzzle-3x3", dataset_type]["train_path"], layout)
        assert (np.diff(arrays["button_states"], axis=0) != 0).any()
    # play: no random actions, so the gripper_always_closed oracles keep it shut after the first steps
    play = load_npz(suite_collected["puzzle-3x3", "play"]["train_path"], layout)
    opening = play["observations"][:, layout.state_dims("gripper_opening")[0]]
    assert np.median(opening[10:EP_LEN]) > 0.5 * opening.max()


def test_protocol_per_env_follows_commands_sh():
    def proto(env, t):
        return CollectConfig(env=env, dataset_type=t).protocol

    assert proto("puzzle-3x3", "noisy")["p_random_action"] == 0.2
    assert (
        proto("cube-double", "noisy")["p_random_action"] == proto("scene", "noisy")["p_random_action"] == 0.1
    )
    assert all(proto(e, "play")["p_random_action"] == 0 for e in ("cube-double", "scene", "puzzle-3x3"))
    assert p_stack_range("cube-double-v0") == (0.0, 0.25) and p_stack_range("cube-single-v0") == (0.0, 0.0)
    assert CollectConfig(env="scene", dataset_type="noisy").dataset_name == "scene-noisy-v0"
    with pytest.raises(ConfigError, match="Supported env names"):
        CollectConfig(env="cube-sextuple", save_path="x.npz")  # before any work


def test_oracles_per_subtask_type():
    from lerobot_near.datasets.collect import _make_env_and_oracles

    proto = CollectConfig(env="scene", dataset_type="noisy").protocol
    env, oracles = _make_env_and_oracles("scene-v0", proto, EP_LEN)
    assert sorted(oracles) == ["button", "cube", "drawer", "window"]
    # as generate_manipspace.py passes it (its reset() sets 200 again)
    assert oracles["cube"]._max_step == 100
    env, oracles = _make_env_and_oracles("puzzle-3x3-v0", CollectConfig(env="puzzle-3x3").protocol, EP_LEN)
    assert list(oracles) == ["button"] and oracles["button"]._gripper_always_closed


def test_p_stack_is_drawn_per_episode_and_passed_to_every_new_target(monkeypatch, tmp_path):
    seen = []
    from ogbench.manipspace.envs.cube_env import CubeEnv

    original = CubeEnv.set_new_target

    def recording(self, return_info=True, p_stack=0.5):
        if return_info:  # the collector's calls (the env's own reset draws a first target with the default)
            seen.append(p_stack)
        return original(self, return_info=return_info, p_stack=p_stack)

    monkeypatch.setattr(CubeEnv, "set_new_target", recording)
    report = collect_dataset(
        CollectConfig(
            env="cube-double",
            save_path=str(tmp_path / "c.npz"),
            num_episodes=2,
            num_val_episodes=0,
            episode_length=200,
            num_workers=0,
        )
    )
    assert report["summary"]["train"]["segments_per_episode"] >= 1
    drawn = sorted(set(seen))
    assert len(drawn) == 2 and all(0.0 <= p <= 0.25 for p in drawn)  # one draw per episode, in U(0, 0.25)


def test_scene_health_check_and_redo(monkeypatch, tmp_path):
    ok = np.zeros((5, 25))
    ok[:, 14:17] = [0.4, 0.0, 0.02]
    assert is_healthy_scene_episode(ok)
    far_right, far_left, in_drawer = ok.copy(), ok.copy(), ok.copy()
    far_right[2, 15] = 0.29
    far_left[2, 15] = -0.31
    in_drawer[2, 15:17] = [-0.31, 0.07]
    assert not is_healthy_scene_episode(far_right) and not is_healthy_scene_episode(far_left)
    assert is_healthy_scene_episode(in_drawer)

    def run(name):
        cfg = CollectConfig(
            env="scene",
            save_path=str(tmp_path / f"{name}.npz"),
            num_episodes=1,
            num_val_episodes=0,
            episode_length=30,
            num_workers=0,
        )
        return load_npz(collect_dataset(cfg)["train_path"], NpzLayout.of_env("scene-v0"))

    first = run("first")
    calls = []
    monkeypatch.setattr(
        collect_mod, "is_healthy_scene_episode", lambda qpos: calls.append(1) or len(calls) > 1
    )
    redone = run("redone")
    assert len(calls) == 2  # the first attempt was rejected and the episode collected again from new seeds
    assert not np.array_equal(first["observations"], redone["observations"])


def test_suite_collection_is_byte_identical_across_workers(tmp_path):
    import hashlib

    paths = []
    for workers in (0, 2):
        cfg = CollectConfig(
            env="puzzle-3x3",
            dataset_type="noisy",
            save_path=str(tmp_path / f"w{workers}.npz"),
            num_episodes=2,
            num_val_episodes=1,
            episode_length=20,
            num_workers=workers,
        )
        paths.append(collect_dataset(cfg)["train_path"])
    assert len({hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths}) == 1


# ---- mismatches fail at once, naming both sides ---------------------------------------------------------


def test_converting_with_another_envs_layout_fails_before_writing(suite_collected, tmp_path):
    npz = suite_collected["scene", "play"]["train_path"]
    with pytest.raises(DatasetFormatError, match="layout of cube-double-v0"):
        convert_npz_to_lerobot(npz, "local/x", tmp_path / "out", env="cube-double-v0")
    assert not (tmp_path / "out").exists()


def _near_config(**kw):
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.utils.constants import ACTION, OBS_STATE

    from lerobot_near.policies.near.configuration_near import NEaRConfig

    cfg = NEaRConfig(
        dim_model=16, n_layers=1, n_heads=2, dim_feedforward=32, inverse_dynamics_hidden_dims=[16], **kw
    )
    cfg.input_features = {OBS_STATE: PolicyFeature(FeatureType.STATE, (37,))}
    cfg.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (5,))}
    return cfg


def test_goal_groups_resolve_by_name_and_mismatches_name_both():
    names = list(describe("cube-double-v0").state_names)
    features = {"observation.state": {"names": names, "shape": (37,)}}
    cfg = _near_config(goal_groups=["objects"])
    cfg.set_dataset_feature_metadata(features)
    assert cfg.goal_dims == [19, 20, 21, 28, 29, 30]  # cube 0 and cube 1 positions (ogbench-suite.md §1a)
    cfg = _near_config(goal_groups=["cube_pos"])  # cube-single's name: not in a two-cube dataset
    with pytest.raises(ConfigError, match=r"cube_pos.*cube_0_pos"):
        cfg.set_dataset_feature_metadata(features)
    cfg = _near_config(goal_groups=["objects"], goal_dims=[19, 20, 21])
    with pytest.raises(ConfigError, match="disagree"):
        cfg.set_dataset_feature_metadata(features)
    with pytest.raises(ConfigError, match="per-dim names"):
        _near_config(goal_groups=["objects"]).set_dataset_feature_metadata(
            {"observation.state": {"names": None}}
        )
    with pytest.raises(ConfigError, match="without a dataset"):
        _near_config(goal_groups=["objects"]).validate_features()
    with pytest.raises(ConfigError, match="another env"):
        _near_config(goal_dims=[19, 20, 50]).validate_features()


def test_a_checkpoint_fed_another_envs_states_names_both_envs():
    from lerobot.utils.constants import OBS_STATE

    from lerobot_near.core.constants import OBS_GOAL
    from lerobot_near.policies.near.processor_near import make_near_pre_post_processors

    cfg = _near_config(goal_dims=[19, 20, 21])
    stats = {
        OBS_STATE: {"mean": np.zeros(37), "std": np.ones(37), "min": -np.ones(37), "max": np.ones(37)},
        "action": {"mean": np.zeros(5), "std": np.ones(5), "min": -np.ones(5), "max": np.ones(5)},
    }
    pre, _ = make_near_pre_post_processors(cfg, stats)
    with pytest.raises(
        ValueError, match=r"28 dims \(OGBench's cube-single-v0\).*37-dim states \(OGBench's cube-double-v0\)"
    ):
        pre({OBS_STATE: torch.zeros(1, 28), OBS_GOAL: torch.zeros(1, 28)})


# ---- lerobot-eval's env against OGBench's own evaluation loop --------------------------------------------


def _ogbench_episode(env, task_id: int, seed: int, actions: np.ndarray) -> tuple[int, bool, np.ndarray]:
    """OGBench's impls/utils/evaluation.py loop: reset on the task, step until terminated or truncated."""
    ob, info = env.reset(seed=seed, options={"task_id": task_id})
    done, length, obs = False, 0, [ob]
    while not done:
        ob, _, terminated, truncated, info = env.step(actions[length])
        done = terminated or truncated
        length += 1
        obs.append(ob)
    return length, bool(info["success"]), np.asarray(obs)


def _our_episode(task: str, task_id: int, seed: int, actions: np.ndarray) -> tuple[int, bool, np.ndarray]:
    from lerobot_near.envs import make_ogbench_env

    env = make_ogbench_env(task=task, task_id=task_id, episode_length=None, render_goal=False, video=False)
    ob, _ = env.reset(seed=seed)
    done, length, obs = False, 0, [ob["agent_pos"]]
    while not done:
        ob, _, terminated, truncated, info = env.step(actions[length])
        done = terminated or truncated
        length += 1
        obs.append(ob["agent_pos"])
    env.close()
    return length, bool(info["is_success"]), np.asarray(obs)


@pytest.mark.slow
@pytest.mark.parametrize("env", SUITE_ENVS)
def test_eval_env_matches_ogbench_evaluation_loop(env, monkeypatch):
    """Same seed and actions: the same states, episode length (the eval horizon on failure) and success; and
    when OGBench's success test fires at step k, both loops end there with success."""
    horizon = describe(env).max_episode_steps
    actions = np.random.default_rng(0).uniform(-1, 1, size=(horizon, 5))
    raw = make_ogbench(resolve_task(env))
    theirs = _ogbench_episode(raw, task_id=2, seed=3, actions=actions)
    ours = _our_episode(env, task_id=2, seed=3, actions=actions)
    assert theirs[:2] == ours[:2] == (horizon, False)
    # ours are float32, as LeRobot's features
    np.testing.assert_allclose(theirs[2], ours[2], rtol=0, atol=1e-6)

    env_class = type(raw.unwrapped)
    class_reset, class_post_step = env_class.reset, env_class.post_step

    def reset(self, *args, **kwargs):
        out = class_reset(self, *args, **kwargs)
        self._steps_since_reset = 0  # the goal's own random steps in reset() do not count
        return out

    def post_step(self):
        class_post_step(self)
        self._steps_since_reset = getattr(self, "_steps_since_reset", 0) + 1
        if self._steps_since_reset >= 7:
            self._success = True

    monkeypatch.setattr(env_class, "reset", reset)
    monkeypatch.setattr(env_class, "post_step", post_step)
    raw = make_ogbench(resolve_task(env))
    theirs = _ogbench_episode(raw, task_id=2, seed=3, actions=actions)
    ours = _our_episode(env, task_id=2, seed=3, actions=actions)
    assert theirs[:2] == ours[:2] == (7, True)


def test_window_reach_counts_moves_in_radii_and_each_tasks_objects(tmp_path):
    """benchmarks.window_reach: a cube moved 1 obs unit (0.1 m) is 2.5 success radii away, windows stay inside
    episodes, and OGBench's cube-double tasks move one cube (task 1) or both (tasks 2-5)."""
    from benchmarks.window_reach import report, task_moves, window_moves
    from lerobot_near.envs.layout import goal_object_groups

    spec = describe("cube-double-v0")
    groups = goal_object_groups(spec.state_names, ["objects"])
    (_, cube0), (_, cube1) = groups
    obs = np.zeros((40, spec.obs_dim), np.float32)
    obs[10:20, cube0[0]] = 1.0  # episode 0 (frames 0-19): cube 0 moves 1 unit in x at frame 10
    obs[20:, cube1[1]] = 5.0  # episode 1 starts with cube 1 elsewhere: no window may span the two
    terminals = np.zeros(40, bool)
    terminals[[19, 39]] = True
    m = window_moves(obs, terminals, span=12, groups=groups, every=1)
    assert m.shape == (2 * (20 - 12), 2)
    np.testing.assert_allclose(m[:8, 0], 2.5)  # every window of episode 0 crosses frame 10
    assert not m[:, 1].any() and not m[8:].any()

    tasks = task_moves("cube-double-v0", groups)
    assert [int((move > 1).sum()) for _, move in tasks] == [1, 2, 2, 2, 2]
    np.savez(tmp_path / "d.npz", observations=obs, terminals=terminals)
    text = report(tmp_path / "d.npz", "cube-double-v0", spans=[12], every=1)
    assert "| 12 | 50.0 | 0.0 |" in text  # half the windows (episode 0's) change one cube, none both


def test_diagnose_records_when_each_object_reached_its_goal():
    """lerobot-near-diagnose's per-object progress: a failed two-cube episode says which cube got there, when,
    and whether it stayed (OGBench's radius: 0.04 m = 0.4 obs units)."""
    from lerobot.utils.constants import OBS_STATE

    from lerobot_near.core.constants import OBS_GOAL
    from lerobot_near.envs.layout import goal_object_groups
    from lerobot_near.tools.diagnostics import object_progress

    spec = describe("cube-double-v0")
    groups = goal_object_groups(spec.state_names, ["objects"])
    (_, cube0), (_, cube1) = groups
    state = torch.zeros(1, 8, spec.obs_dim)
    goal = torch.zeros(1, 8, spec.obs_dim)
    goal[..., cube0[0]] = 1.0
    goal[..., cube1[1]] = 1.0
    state[0, 3:5, cube0[0]] = 0.7  # cube 0 within 0.3 < 0.4 of its goal at steps 3-4, then back where it was
    state[0, 4:, cube1[1]] = 0.65  # cube 1 within 0.35 from step 4 on
    progress = object_progress({OBS_STATE: state, OBS_GOAL: goal}, groups)
    assert progress == [
        {
            "group": "cube_0_pos",
            "first_at_goal": 3,
            "at_goal_at_end": False,
            "start_radii": 2.5,
            "closest_radii": 0.75,
        },
        {
            "group": "cube_1_pos",
            "first_at_goal": 4,
            "at_goal_at_end": True,
            "start_radii": 2.5,
            "closest_radii": 0.88,
        },
    ]
    state[0, :, cube1[1]] = 0.5  # 0.5 > 0.4: never counted
    assert object_progress({OBS_STATE: state, OBS_GOAL: goal}, groups)[1]["first_at_goal"] is None
