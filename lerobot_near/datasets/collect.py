"""``lerobot-near-collect``: regenerate OGBench's manipulation datasets offline with its own scripted oracles.

Follows OGBench's ``data_gen_scripts/generate_manipspace.py`` as run by its ``commands.sh`` for the
state-based ``{cube-single,cube-double,cube-triple,scene,puzzle-3x3,puzzle-4x4}-{play,noisy}-v0``: the env in
``mode='data_collection'`` with ``terminate_at_goal=False``; 1001-step episodes; a new subtask is drawn with
``set_new_target`` as soon as the oracle reports done, and the oracle of that subtask's type takes over;
``num_episodes`` train episodes plus ``num_episodes // 10`` val episodes.

* ``play``:  the ``*PlanOracle`` of each subtask type (open-loop plan, noise 0.1 smoothed with sigma 0.5).
* ``noisy``: the ``*MarkovOracle`` (``min_norm=0.4``), per-episode noise level xi ~ U(0, 0.1) with Gaussian
  action noise std (xi, xi, xi, 3xi, 10xi), and a uniform random action with probability 0.1 (0.2 for puzzle).
* cube: the stacking probability is drawn per episode (``P_STACK``); scene: cube/button/drawer/window oracles
  (scene's Markov cube oracle gets ``max_step=100`` as OGBench passes it), and an episode whose cube leaves
  the table's visible part is redone (OGBench's health check); puzzle: button oracles with
  ``gripper_always_closed=True``. Envs with buttons also store ``button_states``.

OGBench never seeds its generator, so two runs differ. Here every random source (the env's reset seed, the
global ``np.random`` that the oracles and env draw from, the loop's own noise and the action space) is
seeded per episode from ``(seed, split, episode index)``: the output is byte-identical for a seed,
whatever the number of workers.

Output: ``<save_path>`` (train) and ``<save_path minus .npz>-val.npz``, in the official npz layout
(see ``npz_format``). ``--convert=true`` then runs ``lerobot-near-convert`` on them.

Example::

    lerobot-near-collect --env=cube-double --dataset_type=noisy --save_path=data/cube-double-noisy-v0.npz
"""

import json
import logging
import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_near.core.atomic import atomic_outputs, check_free, is_regular_file
from lerobot_near.core.cli import run_cli
from lerobot_near.datasets.npz_format import NpzLayout, episode_bounds, save_npz, val_path_for
from lerobot_near.envs.layout import group_of

logger = logging.getLogger(__name__)

# Per dataset type: OGBench's commands.sh flags plus generate_manipspace.py's defaults.
PROTOCOLS = {
    "play": dict(oracle="plan", noise=0.1, noise_smoothing=0.5, p_random_action=0.0),
    "noisy": dict(oracle="markov", noise=0.1, min_norm=0.4, p_random_action=0.1),
}
# commands.sh passes --p_random_action=0.2 for puzzle-*-noisy (0.1 for cube and scene).
P_RANDOM_ACTION = {("puzzle", "noisy"): 0.2}
# generate_manipspace.py's per-episode stacking probability U(lo, hi), by number of cubes; 0.5 otherwise.
P_STACK = {
    "single": (0.0, 0.0),
    "double": (0.0, 0.25),
    "triple": (0.05, 0.35),
    "quadruple": (0.1, 0.5),
    "octuple": (0.0, 0.35),
}
SPLITS = {"train": 0, "val": 1}
MAX_HEALTH_RETRIES = 100  # scene episodes redone before giving up (OGBench retries forever)


def env_family(env_id: str) -> str:
    """``cube-double-v0`` -> ``cube``, ``scene-v0`` -> ``scene``, ``puzzle-3x3-v0`` -> ``puzzle``."""
    return env_id.split("-")[0]


def p_stack_range(env_id: str) -> tuple[float, float]:
    words = env_id.split("-")
    return P_STACK.get(words[1], (0.5, 0.5)) if env_family(env_id) == "cube" else (0.5, 0.5)


@dataclass
class CollectConfig:
    # OGBench state-based manipulation env: cube-single, cube-double, cube-triple, scene, puzzle-3x3,
    # puzzle-4x4 (an env id such as cube-double-v0 works too).
    env: str = "cube-single"
    # 'play' (plan oracles, correlated noise) or 'noisy' (Markov oracles, Gaussian noise, random actions).
    dataset_type: str = "play"
    # Train npz; val goes next to it as '<name>-val.npz'. Default: data/<env>-<type>-v0.npz
    save_path: str | None = None
    # Train episodes; OGBench uses 1000.
    num_episodes: int = 1000
    # Val episodes; default num_episodes // 10 as in OGBench.
    num_val_episodes: int | None = None
    # Steps per episode; OGBench uses 1001 (the TimeLimit truncates there).
    episode_length: int = 1001
    # Every episode's randomness derives from (seed, split, episode index): same seed, same bytes.
    seed: int = 0
    # Worker processes (0 or 1: collect in this process).
    num_workers: int = 2
    # Replace existing npz files (never done silently).
    overwrite: bool = False
    # Also convert both npz files to LeRobotDatasets, as lerobot-near-convert --npz_path=<save_path> would.
    convert: bool = False
    # With --convert: repo id (default local/<env>-<type>); val goes to '<repo_id>-val'.
    repo_id: str | None = None
    # With --convert: dataset folder (default $HF_LEROBOT_HOME/<repo_id>); val goes to '<root>-val'.
    root: str | None = None
    # With --convert: upload both datasets with LeRobot's push_to_hub.
    push_to_hub: bool = False

    def __post_init__(self):
        if self.dataset_type not in PROTOCOLS:
            raise ValueError(f"dataset_type must be one of {list(PROTOCOLS)}, got {self.dataset_type!r}")
        if self.num_episodes < 1 or self.episode_length < 1:
            raise ValueError("num_episodes and episode_length must be positive")
        self.env_id  # an unknown env fails here, naming the supported ones  # noqa: B018
        if self.save_path is None:
            self.save_path = f"data/{self.dataset_name}.npz"
        if not str(self.save_path).endswith(".npz"):
            raise ValueError(f"save_path must end with .npz, got {self.save_path!r}")
        if self.num_val_episodes is None:
            self.num_val_episodes = self.num_episodes // 10
        if self.num_val_episodes < 0:
            raise ValueError(f"num_val_episodes must be >= 0 (0: no val split), got {self.num_val_episodes}")

    @property
    def env_id(self) -> str:
        """The OGBench env id (``cube-double-v0``); an unknown env fails with the supported ones named."""
        from lerobot_near.envs.names import resolve_task

        name = self.env if self.env.rsplit("-", 1)[-1].startswith("v") else f"{self.env}-v0"
        return resolve_task(name).env_id

    @property
    def dataset_name(self) -> str:
        """OGBench's name for what this collects, e.g. ``cube-double-noisy-v0``."""
        stem, version = self.env_id.rsplit("-", 1)
        return f"{stem}-{self.dataset_type}-{version}"

    @property
    def protocol(self) -> dict:
        proto = dict(PROTOCOLS[self.dataset_type])
        proto["p_random_action"] = P_RANDOM_ACTION.get(
            (env_family(self.env_id), self.dataset_type), proto["p_random_action"]
        )
        return proto


# ---- one episode -------------------------------------------------------------------------------------

_worker: dict = {}


def make_oracles(env, env_id: str, proto: dict) -> dict:
    """generate_manipspace.py's oracles, keyed by the subtask type ``info['privileged/target_task']``."""
    from ogbench.manipspace.oracles.markov.button_markov import ButtonMarkovOracle
    from ogbench.manipspace.oracles.markov.cube_markov import CubeMarkovOracle
    from ogbench.manipspace.oracles.markov.drawer_markov import DrawerMarkovOracle
    from ogbench.manipspace.oracles.markov.window_markov import WindowMarkovOracle
    from ogbench.manipspace.oracles.plan.button_plan import ButtonPlanOracle
    from ogbench.manipspace.oracles.plan.cube_plan import CubePlanOracle
    from ogbench.manipspace.oracles.plan.drawer_plan import DrawerPlanOracle
    from ogbench.manipspace.oracles.plan.window_plan import WindowPlanOracle

    family = env_family(env_id)
    if proto["oracle"] == "markov":
        markov = dict(env=env, min_norm=proto["min_norm"])
        if family == "cube":
            return {"cube": CubeMarkovOracle(**markov)}
        if family == "scene":
            return {
                "cube": CubeMarkovOracle(**markov, max_step=100),
                "button": ButtonMarkovOracle(**markov),
                "drawer": DrawerMarkovOracle(**markov),
                "window": WindowMarkovOracle(**markov),
            }
        return {"button": ButtonMarkovOracle(**markov, gripper_always_closed=True)}
    plan = dict(env=env, noise=proto["noise"], noise_smoothing=proto["noise_smoothing"])
    if family == "cube":
        return {"cube": CubePlanOracle(**plan)}
    if family == "scene":
        return {
            "cube": CubePlanOracle(**plan),
            "button": ButtonPlanOracle(**plan),
            "drawer": DrawerPlanOracle(**plan),
            "window": WindowPlanOracle(**plan),
        }
    return {"button": ButtonPlanOracle(**plan, gripper_always_closed=True)}


def _make_env_and_oracles(env_id: str, proto: dict, episode_length: int):
    # Imported here: ogbench pulls in MuJoCo, which the converter-only path does not need.
    from lerobot_near.envs.headless import import_ogbench

    ogbench = import_ogbench()
    stem, version = env_id.rsplit("-", 1)
    env = ogbench.make_env_and_datasets(
        f"{stem}-play-{version}",  # the env only: play and noisy name the same env
        env_only=True,
        terminate_at_goal=False,
        mode="data_collection",
        max_episode_steps=episode_length,
    )
    return env, make_oracles(env, env_id, proto)


def _init_worker(env_id: str, proto: dict, episode_length: int, seed: int, layout: NpzLayout) -> None:
    _worker.update(
        env_oracles=_make_env_and_oracles(env_id, proto, episode_length),
        env_id=env_id,
        proto=proto,
        seed=seed,
        layout=layout,
    )


def _episode_task(job: tuple[str, int]) -> tuple[dict[str, np.ndarray], int]:
    split, ep_idx = job
    env, oracles = _worker["env_oracles"]
    w = _worker
    return collect_episode(env, oracles, w["env_id"], w["proto"], w["layout"], w["seed"], split, ep_idx)


def is_healthy_scene_episode(qpos: np.ndarray) -> bool:
    """OGBench's scene health check: the cube (qpos 14:17) never goes too far right (y >= 0.29), nor too far
    left (y <= -0.3) unless it is in the drawer (z in [0.06, 0.08]); otherwise goal images get ambiguous."""
    xyz = qpos[:, 14:17]
    too_right = (xyz[:, 1] >= 0.29).any()
    too_left = ((xyz[:, 1] <= -0.3) & ((xyz[:, 2] < 0.06) | (xyz[:, 2] > 0.08))).any()
    return not (too_right or too_left)


def collect_episode(
    env, oracles, env_id: str, proto: dict, layout: NpzLayout, seed: int, split: str, ep_idx: int
):
    """Roll out one episode as generate_manipspace.py does; return (npz rows, number of finished subtasks).

    A scene episode that fails the health check is redone from fresh seeds (attempt k uses the spawn key
    ``(split, ep_idx, k)``). The global ``np.random`` state is restored afterwards, so calling this in-process
    leaves the caller's random stream alone.
    """
    saved_global = np.random.get_state()
    try:
        for attempt in range(MAX_HEALTH_RETRIES + 1):
            key = (SPLITS[split], ep_idx) if attempt == 0 else (SPLITS[split], ep_idx, attempt)
            rows, segments = _rollout(
                env, oracles, env_id, proto, layout, np.random.SeedSequence(seed, spawn_key=key)
            )
            if env_family(env_id) != "scene" or is_healthy_scene_episode(rows["qpos"]):
                return rows, segments
            logger.info(
                "%s episode %d attempt %d failed the scene health check; redoing it", split, ep_idx, attempt
            )
        raise RuntimeError(
            f"{split} episode {ep_idx}: {MAX_HEALTH_RETRIES + 1} attempts failed the health check"
        )
    finally:
        np.random.set_state(saved_global)


def _rollout(env, oracles, env_id: str, proto: dict, layout: NpzLayout, seed_seq: np.random.SeedSequence):
    seeds = seed_seq.generate_state(4)
    np.random.seed(seeds[1])  # the oracles' keyframe and noise draws, and ogbench's own np.random calls
    # this loop's draws (p_stack, xi, random-action coin, Gaussian noise)
    rng = np.random.default_rng(seeds[2])
    # ManipSpaceEnv.action_space is a property that builds a fresh, entropy-seeded Box on every access,
    # so seeding env.action_space does nothing: keep one Box and seed that (same uniform [-1, 1]^5 draw).
    random_action_space = env.action_space
    random_action_space.seed(int(seeds[3]))
    ob, info = env.reset(seed=int(seeds[0]))
    lo, hi = p_stack_range(env_id)
    p_stack = rng.uniform(lo, hi) if hi > lo else lo
    if proto["oracle"] == "markov":
        xi = rng.uniform(0, proto["noise"])
        noise_std = np.array([xi, xi, xi, xi * 3, xi * 10])
    agent = oracles[info["privileged/target_task"]]
    agent.reset(ob, info)
    keys = layout.all_keys
    rows = {key: [] for key in keys}
    segments = 0
    done = False
    while not done:
        if rng.random() < proto["p_random_action"]:
            action = random_action_space.sample()
        else:
            action = np.array(agent.select_action(ob, info))
            if proto["oracle"] == "markov":
                action = action + rng.normal(0, noise_std, action.shape)
        action = np.clip(action, -1, 1)
        next_ob, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        if agent.done:
            segments += 1
            agent_ob, agent_info = env.unwrapped.set_new_target(p_stack=p_stack)
            agent = oracles[agent_info["privileged/target_task"]]
            agent.reset(agent_ob, agent_info)
        rows["observations"].append(ob)
        rows["actions"].append(action)
        rows["terminals"].append(done)
        rows["qpos"].append(info["prev_qpos"])
        rows["qvel"].append(info["prev_qvel"])
        if "button_states" in rows:
            rows["button_states"].append(info["prev_button_states"])
        ob = next_ob
    return {key: np.array(rows[key], dtype=keys[key][0]) for key in keys}, segments


# ---- a whole dataset -----------------------------------------------------------------------------------


def _run_jobs(cfg: CollectConfig, jobs: list[tuple[str, int]], layout: NpzLayout):
    desc = f"collect {cfg.dataset_name}"
    args = (cfg.env_id, cfg.protocol, cfg.episode_length, cfg.seed, layout)
    if cfg.num_workers <= 1:
        env, oracles = _make_env_and_oracles(cfg.env_id, cfg.protocol, cfg.episode_length)
        episode = (cfg.env_id, cfg.protocol, layout, cfg.seed)
        results = (collect_episode(env, oracles, *episode, *job) for job in jobs)
        results = list(tqdm(results, total=len(jobs), desc=desc, unit="ep"))
        env.close()
        return results
    # spawn: workers start clean (no inherited MuJoCo/torch state), whatever the parent imported.
    ctx = mp.get_context("spawn")
    with ctx.Pool(cfg.num_workers, initializer=_init_worker, initargs=args) as pool:
        return list(tqdm(pool.imap(_episode_task, jobs), total=len(jobs), desc=desc, unit="ep"))


def dataset_summary(
    arrays: dict[str, np.ndarray], layout: NpzLayout, segments: list[int] | None = None
) -> dict:
    """Numbers to compare play and noisy by: subtasks/episode, action std, cube travel, button presses."""
    bounds = episode_bounds(arrays["terminals"])
    summary = {
        "episodes": len(bounds),
        "rows": len(arrays["terminals"]),
        "action_std": arrays["actions"].astype(np.float64).std(axis=0).round(3).tolist(),
    }
    cubes = sorted(
        {
            group_of(n)
            for n in layout.state_names
            if group_of(n).startswith("cube") and group_of(n).endswith("_pos")
        }
    )
    for cube_group in cubes:  # positions are scaled x10 in the observation: metres here
        cube = arrays["observations"][:, layout.state_dims(cube_group)].astype(np.float64) / 10.0
        travel = [np.linalg.norm(np.diff(cube[s:e], axis=0), axis=1).sum() for s, e in bounds]
        net = [np.linalg.norm(cube[e - 1] - cube[s]) for s, e in bounds]
        name = cube_group.removesuffix("_pos")
        summary[f"{name}_travel_m_per_episode"] = float(np.mean(travel))
        summary[f"{name}_net_displacement_m_per_episode"] = float(np.mean(net))
        summary[f"{name}_xyz_std_m"] = cube.std(axis=0).round(4).tolist()
        summary[f"{name}_lifted_fraction"] = float((cube[:, 2] > 0.04).mean())
    if "button_states" in arrays:
        changes = [int((np.diff(arrays["button_states"][s:e], axis=0) != 0).sum()) for s, e in bounds]
        summary["button_changes_per_episode"] = float(np.mean(changes))
    if segments is not None:
        summary["segments_per_episode"] = float(np.mean(segments))
    return summary


def npz_outputs(cfg: CollectConfig) -> list[Path]:
    """The train npz and, unless --num_val_episodes=0, its '-val.npz' sibling."""
    train_path = Path(cfg.save_path).expanduser()
    return [train_path, val_path_for(train_path)] if cfg.num_val_episodes else [train_path]


def collect_dataset(cfg: CollectConfig) -> dict:
    """Collect train (and val) npz files for ``cfg``; return their paths, timing and ``dataset_summary``."""
    outputs = npz_outputs(cfg)
    for path in outputs:  # before the first episode, not after the last
        check_free(path, cfg.overwrite, is_regular_file, "a file")
    layout = NpzLayout.of_env(cfg.env_id)
    jobs = [("train", i) for i in range(cfg.num_episodes)] + [("val", i) for i in range(cfg.num_val_episodes)]
    with atomic_outputs(outputs, cfg.overwrite, is_regular_file, "a file") as tmps:
        start = time.perf_counter()
        results = _run_jobs(cfg, jobs, layout)
        seconds = time.perf_counter() - start
        splits = {"train": results[: cfg.num_episodes], "val": results[cfg.num_episodes :]}
        summaries = {}
        for split, tmp in zip(("train", "val"), tmps, strict=False):
            arrays = {key: np.concatenate([ep[key] for ep, _ in splits[split]]) for key in layout.all_keys}
            save_npz(tmp, arrays, layout)
            summaries[split] = dataset_summary(arrays, layout, [seg for _, seg in splits[split]])
    report = {
        "dataset": cfg.dataset_name,
        "train_path": str(outputs[0]),
        "val_path": str(outputs[1]) if len(outputs) > 1 else None,
        "seconds": seconds,
        "episodes_per_second": len(jobs) / seconds,
        "summary": summaries,
    }
    logger.info("collected %d episodes in %.1f s -> %s", len(jobs), seconds, ", ".join(map(str, outputs)))
    return report


def _collect_cli(cfg: CollectConfig) -> None:
    convert_cfg = None
    if cfg.convert:
        from lerobot_near.datasets.convert import (
            ConvertConfig,
            check_outputs_free,
            convert_dataset,
            output_roots,
        )

        convert_cfg = ConvertConfig(
            npz_path=str(npz_outputs(cfg)[0]),
            repo_id=cfg.repo_id,
            root=cfg.root,
            val=cfg.num_val_episodes > 0,
            task=cfg.dataset_name.removesuffix("-v0"),
            env=cfg.env_id,
            overwrite=cfg.overwrite,
            push_to_hub=cfg.push_to_hub,
        )
        # the datasets' folders are checked before collecting, so a taken --root costs seconds, not the run
        check_outputs_free(
            output_roots(convert_cfg.repo_id, convert_cfg.root, convert_cfg.val), cfg.overwrite
        )
    report = collect_dataset(cfg)
    print(json.dumps(report, indent=2))
    if convert_cfg is not None:
        convert_dataset(convert_cfg)


def main() -> None:
    run_cli(CollectConfig, _collect_cli)


if __name__ == "__main__":
    main()
