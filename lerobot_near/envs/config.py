"""`--env.type=ogbench`: OGBench's goal-conditioned evaluation as a LeRobot env config.

`create_envs` returns `{suite: {task_id: VectorEnv}}` with one vector env per OGBench task, so
`lerobot-eval` runs `--eval.n_episodes` episodes of *each* task and writes one `per_task` entry per task
(`task_group` = suite, e.g. "cube-single"; `task_id` = OGBench's own 1-based id), the suite average in
`per_group` and the overall average -- OGBench's protocol (5 tasks x 50 episodes, mean over tasks, since
every task gets the same number of episodes). LeRobot's eval_info has no field for a task's name; it is the
env's `task_description`, and `OGBenchEnvConfig.task_names` maps ids to names.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.envs.utils import _LazyAsyncVectorEnv, freeze_after_episode_end
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_near.core.constants import OBS_GOAL
from lerobot_near.core.errors import ConfigError

from .names import resolve_task
from .ogbench import GYM_ID, OGBenchSpec, describe, make_ogbench_env


@EnvConfig.register_subclass("ogbench")
@dataclass
class OGBenchEnvConfig(EnvConfig):
    """OGBench manipulation env (`task`: env or dataset name) evaluated over its fixed tasks."""

    task: str = "cube-single-v0"
    # OGBench task ids (1-based) to evaluate; None = all of the env's tasks (5 for every manipulation env).
    task_ids: list[int] | None = None
    fps: int = 20  # OGBench's control rate (50 ms steps); also the video frame rate
    episode_length: int | None = None  # None = OGBench's (200 for cube-single)
    render_goal: bool = True  # videos show the goal image beside the live view (a render per reset; needs GL)
    render_shadows: bool = False  # ~4x slower frames with software EGL
    # False: render() gives blank frames, so lerobot-eval (which always records 10 episodes per task) spends
    # no time rendering; for benchmarks and machines without GL.
    video: bool = True
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(
        default_factory=lambda: {ACTION: ACTION, "agent_pos": OBS_STATE, "goal": OBS_GOAL}
    )

    def __post_init__(self):
        spec = self.ogbench_spec  # unknown names fail here, with the list of supported ones
        if self.task_ids is not None:
            bad = [t for t in self.task_ids if t not in spec.task_ids]
            if bad or not self.task_ids:
                raise ConfigError(f"task_ids {self.task_ids} must be a non-empty subset of {spec.task_ids}.")
        if self.episode_length is not None and self.episode_length < 1:
            raise ConfigError(f"episode_length must be positive, got {self.episode_length}.")
        if self.fps <= 0:
            raise ConfigError(f"fps must be positive, got {self.fps}.")
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(spec.action_dim,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(spec.obs_dim,)),
            "goal": PolicyFeature(type=FeatureType.STATE, shape=(spec.goal_dim,)),
        }

    @property
    def ogbench_spec(self) -> OGBenchSpec:
        return describe(self.task)

    @property
    def suite(self) -> str:
        return resolve_task(self.task).suite

    @property
    def selected_task_ids(self) -> list[int]:
        return list(self.task_ids) if self.task_ids is not None else self.ogbench_spec.task_ids

    @property
    def task_names(self) -> dict[int, str]:
        return dict(zip(self.ogbench_spec.task_ids, self.ogbench_spec.task_names, strict=True))

    @property
    def max_episode_steps(self) -> int:
        return self.episode_length or self.ogbench_spec.max_episode_steps

    @property
    def package_name(self) -> str:
        return "lerobot_near.envs.ogbench"

    @property
    def gym_id(self) -> str:
        return GYM_ID

    @property
    def gym_kwargs(self) -> dict:
        """Keyword arguments of `make_ogbench_env`, bar `task_id`."""
        return {
            "task": self.task,
            "episode_length": self.max_episode_steps,
            "render_goal": self.render_goal,
            "render_shadows": self.render_shadows,
            "video": self.video,
            "render_fps": self.fps,
            "disable_env_checker": self.disable_env_checker,
        }

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """One vector env of `n_envs` copies per task id, like LeRobot's LIBERO suites.

        Sync: NEXT_STEP autoreset behind LeRobot's FreezeAfterEpisodeEnd, so a sub-env that finished early
        costs nothing while the batch runs on. Async (n_envs > 1): LeRobot's lazy forkserver vector env
        (same autoreset and freeze), whose workers start only when their task is evaluated.
        """
        kwargs = dict(self.gym_kwargs, ogbench_spec=self.ogbench_spec)
        envs: dict[int, gym.vector.VectorEnv] = {}
        spaces = None
        for task_id in self.selected_task_ids:
            fns = [functools.partial(make_ogbench_env, task_id=task_id, **kwargs) for _ in range(n_envs)]
            if use_async_envs and n_envs > 1:
                if spaces is None:  # the env builds OGBench lazily, so probing one instance is cheap
                    probe = fns[0]()
                    spaces = (probe.observation_space, probe.action_space, probe.metadata)
                    probe.close()
                envs[task_id] = _LazyAsyncVectorEnv(fns, *spaces)
            else:
                envs[task_id] = gym.vector.SyncVectorEnv(
                    [freeze_after_episode_end(fn) for fn in fns],
                    autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP,
                )
        return {self.suite: envs}
