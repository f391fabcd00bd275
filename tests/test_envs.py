"""The `ogbench` LeRobot env: OGBench's goal, task starts, success, time limit, per-task eval, videos.

Success is checked the honest way: OGBench's own scripted oracle (CubeMarkovOracle), fed only what a
policy sees (observation.state / observation.goal), runs inside LeRobot's own `eval_policy_all`.
"""

from __future__ import annotations

import functools
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch
from lerobot.envs.utils import env_to_policy_features, preprocess_observation
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import (
    policy_action_to_transition,
    transition_to_policy_action,
)
from lerobot.scripts.lerobot_eval import eval_policy_all

from lerobot_near.core.errors import ConfigError
from lerobot_near.datasets.npz_format import NpzLayout
from lerobot_near.envs import OGBenchEnvConfig, make_ogbench_env, resolve_task

CUBE = NpzLayout.of_env("cube-single-v0").state_dims("cube_pos")
CENTER = np.array([0.425, 0.0, 0.0])  # OGBench's xyz_center; positions in the observation are (p - c) * 10
JITTER = 0.01 * np.sqrt(2) + 1e-4  # OGBench jitters the cube start by U(-0.01, 0.01) m in x and y


@functools.cache
def cube_single_tasks() -> list[dict]:
    """OGBench's own cube-single task table (names, start and goal positions), from a bare OGBench env."""
    from ogbench.manipspace.envs.cube_env import CubeEnv

    return CubeEnv(env_type="single").task_infos


def cube_xyz(scaled: np.ndarray) -> np.ndarray:
    return np.asarray(scaled[CUBE], dtype=np.float64) / 10 + CENTER


class CubeOraclePolicy(PreTrainedPolicy):
    """OGBench's CubeMarkovOracle driven only by the observation and goal LeRobot passes a policy.

    Records, at each episode start, the task string and the cube start/goal positions it was given.
    """

    config_class = ACTConfig  # any PreTrainedConfig: eval_policy only checks the policy's type
    name = "ogbench_cube_oracle"

    def __init__(self, scripted: bool = True):
        super().__init__(ACTConfig(device="cpu"))
        self.scripted = scripted
        self.episode_starts: list[tuple[list[str], np.ndarray, np.ndarray]] = []
        self._oracles = None

    def reset(self):
        self._oracles = None

    def select_action(self, batch, **kwargs):
        states = batch["observation.state"].double().numpy()
        goals = batch["observation.goal"].double().numpy()
        if self._oracles is None:
            self.episode_starts.append((list(batch["task"]), states[:, CUBE].copy(), goals[:, CUBE].copy()))
            self._oracles = [self._make_oracle() for _ in states]
        if not self.scripted:
            return torch.zeros(len(states), 5)
        actions = [
            o.select_action(None, self._oracle_info(s, g))
            for o, s, g in zip(self._oracles, states, goals, strict=False)
        ]
        return torch.tensor(np.stack(actions), dtype=torch.float32)

    @staticmethod
    def _make_oracle():
        from ogbench.manipspace.oracles.markov.cube_markov import CubeMarkovOracle

        bounds = np.array([[0.25, -0.35, 0.20], [0.6, 0.35, 0.35]])  # only used after success
        oracle = CubeMarkovOracle(env=SimpleNamespace(unwrapped=SimpleNamespace(_arm_sampling_bounds=bounds)))
        oracle.reset(None, None)
        return oracle

    @staticmethod
    def _oracle_info(s: np.ndarray, g: np.ndarray) -> dict:
        """The privileged info the oracle reads, decoded from the 28-d state and the goal state."""

        def yaw(cos_sin):
            return np.array([np.arctan2(cos_sin[1], cos_sin[0])])

        return {
            "proprio/effector_pos": s[12:15] / 10 + CENTER,
            "proprio/effector_yaw": yaw(s[15:17]),
            "proprio/gripper_opening": s[17:18] / 3,
            "proprio/gripper_contact": s[18:19],
            "privileged/target_block": 0,
            "privileged/block_0_pos": cube_xyz(s),
            "privileged/block_0_yaw": yaw(s[26:28]),
            "privileged/target_block_pos": cube_xyz(g),
            "privileged/target_block_yaw": yaw(g[26:28]),
        }

    def forward(self, batch):
        raise NotImplementedError

    def predict_action_chunk(self, batch, **kwargs):
        raise NotImplementedError

    def get_optim_params(self):
        return []


def run_lerobot_eval(envs, policy, n_episodes, **kwargs):
    identity = PolicyProcessorPipeline(steps=[])
    to_action = PolicyProcessorPipeline(
        steps=[], to_transition=policy_action_to_transition, to_output=transition_to_policy_action
    )
    return eval_policy_all(
        envs, policy, identity, identity, identity, to_action, n_episodes, start_seed=1000, **kwargs
    )


# --- names -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "env_id", "suite"),
    [
        ("cube-single-v0", "cube-single-v0", "cube-single"),
        ("cube-single-play-v0", "cube-single-v0", "cube-single"),
        ("cube-single-noisy-v0", "cube-single-v0", "cube-single"),
        ("cube-double-play-v0", "cube-double-v0", "cube-double"),
        ("scene-play-v0", "scene-v0", "scene"),
        ("puzzle-3x3-noisy-v0", "puzzle-3x3-v0", "puzzle-3x3"),
        ("cube-single-play-oraclerep-v0", "cube-single-v0", "cube-single-oraclerep"),
    ],
)
def test_names_map_to_their_env(name, env_id, suite):
    task = resolve_task(name)
    assert (task.env_id, task.suite) == (env_id, suite)
    assert task.oracle_rep == ("oraclerep" in name)


@pytest.mark.parametrize(
    ("name", "hint"),
    [
        ("cube-singel-play-v0", ""),
        ("cube-single-paly-v0", ""),
        ("antmaze-large-navigate-v0", ""),
        ("visual-cube-single-play-v0", "Pixel-based"),
        ("cube-single-singletask-task1-v0", "Single-task"),
    ],
)
def test_unknown_name_fails_listing_supported(name, hint):
    with pytest.raises(ConfigError, match="Supported env names") as err:
        OGBenchEnvConfig(task=name)
    message = str(err.value)
    assert repr(name) in message and hint in message
    for env_id in ("cube-single-v0", "cube-double-v0", "scene-v0", "puzzle-3x3-v0"):
        assert env_id in message


# --- config ------------------------------------------------------------------------------------------


def test_config_features_follow_ogbench():
    cfg = OGBenchEnvConfig()
    assert cfg.type == "ogbench" and cfg.fps == 20 and cfg.suite == "cube-single"
    assert cfg.max_episode_steps == gym.spec("cube-single-v0").max_episode_steps == 200
    assert cfg.task_names == {i + 1: t["task_name"] for i, t in enumerate(cube_single_tasks())}
    assert cfg.selected_task_ids == [1, 2, 3, 4, 5]
    shapes = {k: ft.shape for k, ft in env_to_policy_features(cfg).items()}
    assert shapes == {"action": (5,), "observation.state": (28,), "observation.goal": (28,)}
    assert OGBenchEnvConfig(task_ids=[2, 4]).selected_task_ids == [2, 4]
    for bad in ([0], [6], []):
        with pytest.raises(ConfigError, match="task_ids"):
            OGBenchEnvConfig(task_ids=bad)


def test_other_envs_construct_with_their_dims():
    import ogbench

    name = "cube-double-noisy-v0"
    cfg = OGBenchEnvConfig(task=name, render_goal=False)
    ogb = ogbench.make_env_and_datasets(name, env_only=True)  # OGBench's own mapping, for comparison
    ogb_ob, ogb_info = ogb.reset(options={"task_id": 4})
    assert resolve_task(name).env_id == ogb.spec.id == "cube-double-v0"
    assert cfg.features["agent_pos"].shape == ogb_ob.shape == (37,)
    assert cfg.features["goal"].shape == ogb_info["goal"].shape == (37,)
    assert cfg.max_episode_steps == ogb.spec.max_episode_steps == 500
    envs = cfg.create_envs(n_envs=1)
    assert list(envs) == ["cube-double"] and list(envs["cube-double"]) == [1, 2, 3, 4, 5]
    vec = envs["cube-double"][4]
    obs, _ = vec.reset(seed=[0])
    assert obs["agent_pos"].shape == obs["goal"].shape == (1, 37)
    assert vec.call("task_description") == ("task4_swap",) and vec.call("_max_episode_steps") == (500,)
    obs, *_ = vec.step(np.zeros((1, 5), np.float32))
    assert obs["agent_pos"].shape == (1, 37)
    vec.close()
    # The oracle-representation datasets keep the env but give a position-only goal (3 per cube).
    assert OGBenchEnvConfig(task="cube-single-play-oraclerep-v0").features["goal"].shape == (3,)


# --- one env -----------------------------------------------------------------------------------------


def test_goal_is_ogbench_info_goal_and_stays_fixed():
    env = make_ogbench_env(task_id=3, render_goal=False)
    inner = env.unwrapped.ogbench_env
    seen = {}
    reset = inner.reset

    def spy(**kwargs):
        seen["ob"], seen["info"] = reset(**kwargs)
        seen["options"] = kwargs["options"]
        return seen["ob"], dict(seen["info"])

    inner.reset = spy
    obs, info = env.reset(seed=0, options={"task_id": 1})  # a caller's task_id cannot move the env off task 3
    assert seen["options"]["task_id"] == 3 and info["task_id"] == 3
    np.testing.assert_array_equal(obs["goal"], seen["info"]["goal"].astype(np.float32))
    np.testing.assert_array_equal(obs["agent_pos"], seen["ob"].astype(np.float32))
    assert obs["goal"].dtype == obs["agent_pos"].dtype == np.float32
    task = cube_single_tasks()[2]
    np.testing.assert_allclose(cube_xyz(obs["goal"]), task["goal_xyzs"][0], atol=1e-3)
    for _ in range(3):
        step_obs, *_ = env.step(env.action_space.sample())
        np.testing.assert_array_equal(step_obs["goal"], obs["goal"])
    env.close()


def test_time_limit_truncates_at_200_steps():
    env = make_ogbench_env(task_id=1, render_goal=False)
    assert env.spec.max_episode_steps == 200
    env.reset(seed=0)
    for t in range(1, 201):
        _, reward, terminated, truncated, info = env.step(np.zeros(5, np.float32))
        assert not terminated and not info["is_success"] and reward == 0.0
        assert truncated == (t == 200), t
    env.close()
    assert make_ogbench_env(task_id=1, episode_length=50).spec.max_episode_steps == 50


@pytest.mark.parametrize("mode", [gym.vector.AutoresetMode.SAME_STEP, gym.vector.AutoresetMode.NEXT_STEP])
def test_success_terminates_and_autoreset_keeps_the_task(mode):
    task_id, task = 2, cube_single_tasks()[1]
    vec = gym.vector.SyncVectorEnv(
        [lambda: make_ogbench_env(task_id=task_id, render_goal=False)], autoreset_mode=mode
    )
    vec.reset(seed=[0])
    ogb = vec.envs[0].unwrapped.ogbench_env
    ogb._data.joint("object_joint_0").qpos[:3] = task["goal_xyzs"][0]  # teleport the cube onto its target
    obs, reward, terminated, truncated, info = vec.step(np.zeros((1, 5), np.float32))
    assert terminated[0] and not truncated[0] and reward[0] == 1.0
    step_info = info["final_info"] if mode is gym.vector.AutoresetMode.SAME_STEP else info
    assert step_info["is_success"][0] and step_info["success"][0]
    if mode is gym.vector.AutoresetMode.NEXT_STEP:
        obs, *_ = vec.step(np.zeros((1, 5), np.float32))  # this step is the autoreset
    # The autoreset gave no task_id; the next episode must still be task 2, starting where OGBench says.
    assert np.linalg.norm(cube_xyz(obs["agent_pos"][0])[:2] - task["init_xyzs"][0][:2]) <= JITTER
    np.testing.assert_allclose(cube_xyz(obs["goal"][0]), task["goal_xyzs"][0], atol=1e-3)
    vec.close()


def test_render_returns_rgb_with_goal_image():
    env = make_ogbench_env(task_id=1, render_goal=True)
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (200, 400, 3)
    live, goal = frame[:, :200], frame[:, 200:]
    assert np.abs(live.astype(int) - goal).mean() > 1  # the goal view shows another arm pose / cube place
    env.unwrapped.render_goal = False
    env.reset(seed=0)
    assert env.render().shape == (200, 200, 3)
    env.close()


# --- through LeRobot's evaluation --------------------------------------------------------------------


def test_lerobot_eval_counts_oracle_success_per_task():
    cfg = OGBenchEnvConfig(render_goal=False)
    envs = cfg.create_envs(n_envs=2, use_async_envs=False)
    policy = CubeOraclePolicy()
    # 2 rollouts per task: the 2nd re-resets the same vec env
    info = run_lerobot_eval(envs, policy, n_episodes=3)

    assert [(t["task_group"], t["task_id"]) for t in info["per_task"]] == [
        ("cube-single", k) for k in range(1, 6)
    ]
    for entry in info["per_task"]:
        assert entry["metrics"]["successes"] == [True] * 3
    assert info["per_group"]["cube-single"]["pc_success"] == info["overall"]["pc_success"] == 100.0
    assert info["overall"]["n_episodes"] == 15

    tasks = cube_single_tasks()
    assert len(policy.episode_starts) == 10
    for i, (names, starts, goals) in enumerate(policy.episode_starts):
        task = tasks[i // 2]  # tasks run in order, two rollouts each
        assert names == [task["task_name"]] * 2
        for start, goal in zip(starts, goals, strict=False):
            assert np.linalg.norm(start[:2] / 10 + CENTER[:2] - task["init_xyzs"][0][:2]) <= JITTER
            np.testing.assert_allclose(goal / 10 + CENTER, task["goal_xyzs"][0], atol=1e-3)


def test_lerobot_eval_counts_failure_at_the_time_limit():
    envs = OGBenchEnvConfig(task_ids=[1], render_goal=False).create_envs(n_envs=1)
    info = run_lerobot_eval(envs, CubeOraclePolicy(scripted=False), n_episodes=1)
    assert info["per_task"][0]["metrics"]["successes"] == [False]
    assert info["overall"]["pc_success"] == 0.0


def test_lerobot_eval_async_vector_env():
    envs = OGBenchEnvConfig(task_ids=[2], render_goal=False).create_envs(n_envs=2, use_async_envs=True)
    policy = CubeOraclePolicy()
    obs, _ = envs["cube-single"][2].reset(seed=[0, 1])
    batch = preprocess_observation(obs)
    assert batch["observation.goal"].shape == batch["observation.state"].shape == (2, 28)
    info = run_lerobot_eval(envs, policy, n_episodes=2)
    assert info["per_task"][0]["task_id"] == 2 and info["per_task"][0]["metrics"]["successes"] == [True, True]
    assert policy.episode_starts[0][0] == ["task2_vertical1"] * 2


def test_lerobot_eval_writes_a_video(tmp_path):
    envs = OGBenchEnvConfig(task_ids=[3]).create_envs(n_envs=1)
    info = run_lerobot_eval(
        envs, CubeOraclePolicy(), n_episodes=1, max_episodes_rendered=1, videos_dir=tmp_path
    )
    (video,) = info["per_task"][0]["metrics"]["video_paths"]
    assert video.endswith("cube-single_3/eval_episode_0.mp4")
    import av

    with av.open(video) as container:
        stream = container.streams.video[0]
        assert (stream.width, stream.height) == (400, 200)
        assert stream.frames > 10


def test_video_off_renders_blank_frames_without_gl():
    env = make_ogbench_env("cube-single-v0", task_id=1, render_goal=False, video=False)
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (16, 16, 3) and not frame.any()
    assert env.unwrapped.ogbench_env._renderer is None  # no GL context was ever made
    env.close()
    cfg = OGBenchEnvConfig(video=False)
    assert cfg.gym_kwargs["video"] is False


def test_only_ogbenchs_float32_box_warning_is_silenced():
    """OGBench's float64 Box bounds make gymnasium warn in every process; the plugin silences that one
    message of gymnasium's Box once it imports OGBench, and nothing else."""
    import warnings

    from lerobot_near.envs.headless import import_ogbench

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        import_ogbench()  # puts its narrow filter in front again
        # float64 bounds: the silenced warning
        gym.spaces.Box(low=np.zeros(3), high=np.ones(3), dtype=np.float32)
        assert not [w for w in caught if "precision lowered" in str(w.message)]
        # same words, this module
        warnings.warn("precision lowered by casting to float32", UserWarning, stacklevel=1)
        # float16: another message of Box's
        gym.spaces.Box(low=np.zeros(3), high=np.ones(3), dtype=np.float16)
    messages = [str(w.message) for w in caught]
    assert "precision lowered by casting to float32" in messages, messages
    assert any("float16" in m for m in messages), messages


@pytest.mark.parametrize("task", ["cube-single-v0", "cube-double-v0", "scene-v0", "puzzle-3x3-v0"])
def test_a_closed_env_is_reused_and_plays_the_same_episode_as_a_fresh_one(task):
    """lerobot-eval closes each task's envs before the next: their built OGBench env (0.8 s of MuJoCo
    compilation each) is handed on, and an episode on it is the one a fresh env plays from the same seed, with
    the same goal objects."""
    from lerobot_near.envs import ogbench as ogb

    def episode(env, seed):
        ob, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        obs = [ob["agent_pos"]]
        for _ in range(25):
            ob, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
            obs.append(ob["agent_pos"])
        return np.stack(obs), ob["goal"]

    ogb._IDLE_ENVS.clear()
    first = ogb.OGBenchGoalEnv(task, task_id=2, render_goal=False, video=False)
    episode(first, seed=3)  # another task's episode on it first
    built = first.ogbench_env
    first.close()
    reused = ogb.OGBenchGoalEnv(task, task_id=1, render_goal=False, video=False)
    assert reused.ogbench_env is built and not ogb._IDLE_ENVS[reused._task.make_name]
    states, goal = episode(reused, seed=7)
    ogb._IDLE_ENVS.clear()
    fresh = ogb.OGBenchGoalEnv(task, task_id=1, render_goal=False, video=False)
    assert fresh.ogbench_env is not built
    fresh_states, fresh_goal = episode(fresh, seed=7)
    np.testing.assert_array_equal(states, fresh_states)
    # the task's goal: its objects; the goal state's arm pose comes from OGBench's IK solver, warm-started
    # from its last solve, so it follows the history (as in OGBench's evaluation: one env, every episode)
    dims = list(reused._spec.goal_dims)
    np.testing.assert_array_equal(goal[dims], fresh_goal[dims])
    for env in (reused, fresh):
        env.close()
    ogb._IDLE_ENVS.clear()
