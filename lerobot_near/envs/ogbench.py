"""One OGBench evaluation task as a LeRobot-shaped gym env.

LeRobot's eval loop wants a dict observation (`agent_pos` -> `observation.state`, `goal` ->
`observation.goal`), `info["is_success"]`, a TimeLimit and RGB `render()`. OGBench gives a flat state,
the goal only in the reset info, `info["success"]`, and picks a *random* task whenever `reset()` gets no
`task_id` -- which is what a vector env's autoreset does. So each env here is pinned to one task id and
passes it on every reset, however the reset is triggered.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .headless import import_ogbench
from .layout import object_goal_dims, state_names_of
from .names import OGBenchTask, resolve_task

GYM_ID = "lerobot_near/OGBenchGoal-v0"

# Built OGBench envs that closed OGBenchGoalEnvs handed back, by OGBench env name, for the next one of that
# env in this process. lerobot-eval builds `batch_size` envs per task and closes each task's before the next;
# building one (compiling its MuJoCo model twice: the scene and its IK controller) takes about 0.8 s, a third
# of an evaluation at batch 10 (benchmarks/reports/cpu-1h/release2.md). OGBench's reset re-initialises what an
# episode depends on, so a reused env plays the episode a fresh one plays from the same seed, goal objects
# included (tests/test_envs.py); the goal state's arm pose follows the env's history, as in OGBench's own
# evaluation, which plays every episode on one env.
_IDLE_ENVS: dict[str, list] = {}
MAX_IDLE_ENVS = 64  # per OGBench env: what lerobot-eval's largest batches hold, not an unbounded cache


@dataclass(frozen=True)
class OGBenchSpec:
    """One home for an OGBench env's facts, read from a built instance (dims differ per env: cube-double 37).

    ``max_episode_steps`` is OGBench's eval horizon (its gym registration: cube-single 200, cube-double 500,
    scene 750, puzzle 500); ``goal_dims`` the object dims its success test reads
    (``layout.object_goal_dims``); ``qpos_dim``/``qvel_dim``/``num_buttons`` the widths of a collected
    dataset's ``qpos``, ``qvel`` and ``button_states``.
    """

    env_id: str
    obs_dim: int
    goal_dim: int
    action_dim: int
    max_episode_steps: int
    task_names: tuple[str, ...]  # index k-1 is OGBench's task_id k
    state_names: tuple[str, ...]
    goal_dims: tuple[int, ...]
    qpos_dim: int
    qvel_dim: int
    num_buttons: int

    @property
    def task_ids(self) -> list[int]:
        return list(range(1, len(self.task_names) + 1))


def make_ogbench(task: OGBenchTask) -> gym.Env:
    """The OGBench env, built the way OGBench says to (`make_env_and_datasets(..., env_only=True)`)."""
    return import_ogbench().make_env_and_datasets(task.make_name, env_only=True)


def describe(task: str) -> OGBenchSpec:
    """Probe one instance (about a second, cached per process) so shapes follow the chosen env."""
    return _describe(resolve_task(task))


@functools.cache
def _describe(resolved: OGBenchTask) -> OGBenchSpec:
    env = make_ogbench(resolved)
    try:
        ob, info = env.reset(options={"task_id": 1})
        names = state_names_of(env)
        u = env.unwrapped
        return OGBenchSpec(
            env_id=resolved.env_id,
            obs_dim=int(np.shape(ob)[0]),
            goal_dim=int(np.shape(info["goal"])[0]),
            action_dim=int(env.action_space.shape[0]),
            max_episode_steps=int(env.spec.max_episode_steps),
            task_names=tuple(t["task_name"] for t in u.task_infos),
            state_names=tuple(names),
            goal_dims=tuple(object_goal_dims(names)),
            qpos_dim=int(u._model.nq),
            qvel_dim=int(u._model.nv),
            num_buttons=int(getattr(u, "_num_buttons", 0)),
        )
    finally:
        env.close()


def envs_with_state_dim(width: int) -> list[str]:
    """The supported OGBench envs with ``width``-dim states, for error messages (it builds each env once)."""
    from .names import supported_env_ids

    return [env_id for env_id in supported_env_ids() if describe(env_id).obs_dim == width]


def observation_space(obs_dim: int, goal_dim: int) -> spaces.Dict:
    box = functools.partial(spaces.Box, low=-np.inf, high=np.inf, dtype=np.float32)
    return spaces.Dict({"agent_pos": box(shape=(obs_dim,)), "goal": box(shape=(goal_dim,))})


class OGBenchGoalEnv(gym.Env):
    """OGBench env pinned to one `task_id`; observation `{"agent_pos", "goal"}`, success as `is_success`.

    The OGBench env is built on first reset, so a vector env of many of these is cheap to create and
    LeRobot's async workers each build their own. `render()` shows the goal image beside the live frame
    when `render_goal` (OGBench renders it once per reset). Shadows are off by default: with software
    EGL they make each frame about four times slower and the target is still shown.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        task: str = "cube-single-v0",
        task_id: int = 1,
        render_goal: bool = True,
        render_shadows: bool = False,
        render_fps: int = 20,
        video: bool = True,
        ogbench_spec: OGBenchSpec | None = None,
        render_mode: str | None = "rgb_array",
    ):
        super().__init__()
        self._task = resolve_task(task)
        self._spec = ogbench_spec or describe(task)
        if task_id not in self._spec.task_ids:
            raise ValueError(
                f"task_id {task_id} is not one of {self._task.env_id}'s tasks {self._spec.task_ids}."
            )
        self.task_id = task_id
        # LeRobot reads these through env.call(...) and hands them to the policy as `task`.
        self.task = self.task_description = self._spec.task_names[task_id - 1]
        self.render_goal = render_goal
        self.render_shadows = render_shadows
        self.video = video
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": render_fps}
        self.observation_space = observation_space(self._spec.obs_dim, self._spec.goal_dim)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self._spec.action_dim,), dtype=np.float32)
        self._env: gym.Env | None = None  # OGBench's unwrapped env; the outer TimeLimit is ours
        self._goal: np.ndarray | None = None
        self._goal_frame: np.ndarray | None = None

    @property
    def ogbench_env(self):
        """The unwrapped OGBench env (built on demand), e.g. for tests or oracles."""
        if self._env is None:
            idle = _IDLE_ENVS.get(self._task.make_name)
            self._env = idle.pop() if idle else make_ogbench(self._task).unwrapped
            # the first reset compiles the model, so the renderer can exist
            self._env.reset(options={"task_id": self.task_id})
        return self._env

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset into this env's task; other `options` (e.g. LeRobot's rollout marker) are ignored."""
        super().reset(seed=seed)
        env = self.ogbench_env
        ogb_options = {"task_id": self.task_id}
        if self.render_goal:
            self._configure_renderer()
            ogb_options["render_goal"] = True
        ob, info = env.reset(seed=seed, options=ogb_options)
        self._goal = np.asarray(info["goal"], dtype=np.float32)
        self._goal_frame = info.pop("goal_rendered", None)
        info.update(success=False, is_success=False, task_id=self.task_id)
        return self._observation(ob), info

    def step(self, action):
        """One 50 ms control step; actions are clipped to [-1, 1] as OGBench's evaluation loop does."""
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        ob, reward, terminated, truncated, info = self.ogbench_env.step(action)
        info["is_success"] = bool(info["success"])
        info["task_id"] = self.task_id
        return self._observation(ob), float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray:
        """uint8 HxWx3 front view; with `render_goal`, the episode's goal image to its right (Hx2Wx3).

        With `video=False` a blank 16x16 frame: lerobot-eval renders 10 episodes per task whatever you ask,
        and software rendering would then dominate a benchmark's evaluation time.
        """
        if not self.video:
            return np.zeros((16, 16, 3), dtype=np.uint8)
        self._configure_renderer()
        frame = self.ogbench_env.render()
        if self._goal_frame is not None:
            frame = np.concatenate([frame, self._goal_frame], axis=1)
        return frame

    def close(self):
        """Free the MuJoCo renderer (a GL context; OGBench's own close keeps it), and hand the built OGBench
        env on to the next env of its kind in this process (`_IDLE_ENVS`)."""
        if self._env is not None:
            if getattr(self._env, "_renderer", None) is not None:
                self._env._renderer.close()
                self._env._renderer = None
            idle = _IDLE_ENVS.setdefault(self._task.make_name, [])
            if len(idle) < MAX_IDLE_ENVS:
                idle.append(self._env)
            else:
                self._env.close()
            self._env = None

    def _observation(self, ob) -> dict[str, np.ndarray]:
        return {"agent_pos": np.asarray(ob, dtype=np.float32), "goal": self._goal.copy()}

    def _configure_renderer(self):
        # OGBench keeps one mujoco.Renderer per env (private attributes of its CustomMuJoCoEnv).
        import mujoco

        env = self.ogbench_env
        if env._renderer is None:
            env._initialize_renderer()
        env._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.render_shadows


def make_ogbench_env(
    task: str = "cube-single-v0",
    task_id: int = 1,
    episode_length: int | None = None,
    disable_env_checker: bool = True,
    **kwargs,
) -> gym.Env:
    """`gym.make` of one task with the TimeLimit LeRobot needs (OGBench's episode length unless overridden).

    Module-level so the factories LeRobot pickles into async workers import this module, and with it the
    gym registration below.
    """
    spec = kwargs.pop("ogbench_spec", None) or describe(task)
    return gym.make(
        GYM_ID,
        max_episode_steps=episode_length or spec.max_episode_steps,
        disable_env_checker=disable_env_checker,
        task=task,
        task_id=task_id,
        ogbench_spec=spec,
        **kwargs,
    )


if GYM_ID not in gym.registry:
    gym.register(id=GYM_ID, entry_point=OGBenchGoalEnv)
