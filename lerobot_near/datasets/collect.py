"""``lerobot-near-collect``: regenerate cube-single datasets with OGBench's own scripted oracles, offline.

Follows OGBench's ``data_gen_scripts/generate_manipspace.py`` as run by its ``commands.sh`` for
``cube-single-{play,noisy}-v0``: env ``cube-single-v0`` in ``mode='data_collection'`` with
``terminate_at_goal=False``; 1001-step episodes; a new target is drawn as soon as the oracle reports done;
``num_episodes`` train episodes plus ``num_episodes // 10`` val episodes.

* ``play``:  ``CubePlanOracle(noise=0.1, noise_smoothing=0.5)`` (open-loop plan, temporally correlated noise).
* ``noisy``: ``CubeMarkovOracle(min_norm=0.4)``, per-episode noise level xi ~ U(0, 0.1) with Gaussian action
  noise std (xi, xi, xi, 3xi, 10xi), and a uniform random action with probability 0.1.

OGBench never seeds its generator, so two runs differ. Here every random source (the env's reset seed, the
global ``np.random`` that the oracles and env draw from, the loop's own noise and the action space) is
seeded per episode from ``(seed, split, episode index)``: the output is byte-identical for a seed,
whatever the number of workers.

Output: ``<save_path>`` (train) and ``<save_path minus .npz>-val.npz``, in the official npz layout
(see ``npz_format``). ``--convert=true`` then runs ``lerobot-near-convert`` on them.

Example::

    lerobot-near-collect --dataset_type=noisy --save_path=data/cube-single-noisy-v0.npz --num_workers=2
"""

import json
import logging
import multiprocessing as mp
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_near.datasets.atomic import atomic_outputs, check_free, is_regular_file
from lerobot_near.datasets.cli import run_cli
from lerobot_near.datasets.npz_format import (
    ALL_KEYS,
    episode_bounds,
    save_npz,
    state_dims,
    val_path_for,
)

logger = logging.getLogger(__name__)

# Per dataset type: OGBench's commands.sh flags plus generate_manipspace.py's defaults.
PROTOCOLS = {
    "play": dict(oracle="plan", noise=0.1, noise_smoothing=0.5, p_random_action=0.0),
    "noisy": dict(oracle="markov", noise=0.1, min_norm=0.4, p_random_action=0.1),
}
SPLITS = {"train": 0, "val": 1}


@dataclass
class CollectConfig:
    # 'play' (plan oracle, correlated noise) or 'noisy' (Markov oracle, Gaussian noise, 1 in 10 random).
    dataset_type: str = "play"
    # Train npz; val goes next to it as '<name>-val.npz'. Default: data/cube-single-<type>-v0.npz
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
    # With --convert: repo id (default local/cube-single-<type>); val goes to '<repo_id>-val'.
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
        if self.save_path is None:
            self.save_path = f"data/cube-single-{self.dataset_type}-v0.npz"
        if not str(self.save_path).endswith(".npz"):
            raise ValueError(f"save_path must end with .npz, got {self.save_path!r}")
        if self.num_val_episodes is None:
            self.num_val_episodes = self.num_episodes // 10
        if self.num_val_episodes < 0:
            raise ValueError(f"num_val_episodes must be >= 0 (0: no val split), got {self.num_val_episodes}")


# ---- one episode -------------------------------------------------------------------------------------

_worker: dict = {}


def _make_env_and_oracle(dataset_type: str, episode_length: int):
    # Imported here: ogbench pulls in MuJoCo, which the converter-only path does not need.
    from lerobot_near.envs.headless import import_ogbench

    ogbench = import_ogbench()
    from ogbench.manipspace.oracles.markov.cube_markov import CubeMarkovOracle
    from ogbench.manipspace.oracles.plan.cube_plan import CubePlanOracle

    proto = PROTOCOLS[dataset_type]
    env = ogbench.make_env_and_datasets(
        f"cube-single-{dataset_type}-v0",
        env_only=True,
        terminate_at_goal=False,
        mode="data_collection",
        max_episode_steps=episode_length,
    )
    if proto["oracle"] == "plan":
        oracle = CubePlanOracle(env=env, noise=proto["noise"], noise_smoothing=proto["noise_smoothing"])
    else:
        oracle = CubeMarkovOracle(env=env, min_norm=proto["min_norm"])
    return env, oracle


def _init_worker(dataset_type: str, episode_length: int, seed: int) -> None:
    _worker.update(
        env_oracle=_make_env_and_oracle(dataset_type, episode_length), dataset_type=dataset_type, seed=seed
    )


def _episode_task(job: tuple[str, int]) -> tuple[dict[str, np.ndarray], int]:
    split, ep_idx = job
    env, oracle = _worker["env_oracle"]
    return collect_episode(env, oracle, _worker["dataset_type"], _worker["seed"], split, ep_idx)


def collect_episode(env, oracle, dataset_type: str, seed: int, split: str, ep_idx: int):
    """Roll out one episode as generate_manipspace.py does; return (npz rows, number of finished segments).

    The global ``np.random`` state is restored afterwards, so calling this in-process leaves the caller's
    random stream alone.
    """
    proto = PROTOCOLS[dataset_type]
    seeds = np.random.SeedSequence(seed, spawn_key=(SPLITS[split], ep_idx)).generate_state(4)
    saved_global = np.random.get_state()
    np.random.seed(seeds[1])  # the oracles' keyframe and noise draws, and ogbench's own np.random calls
    rng = np.random.default_rng(seeds[2])  # this loop's draws (xi, random-action coin, Gaussian noise)
    # ManipSpaceEnv.action_space is a property that builds a fresh, entropy-seeded Box on every access,
    # so seeding env.action_space does nothing: keep one Box and seed that (same uniform [-1, 1]^5 draw).
    random_action_space = env.action_space
    random_action_space.seed(int(seeds[3]))
    try:
        ob, info = env.reset(seed=int(seeds[0]))
        if proto["oracle"] == "markov":
            xi = rng.uniform(0, proto["noise"])
            noise_std = np.array([xi, xi, xi, xi * 3, xi * 10])
        oracle.reset(ob, info)
        rows = {key: [] for key in ALL_KEYS}
        segments = 0
        done = False
        while not done:
            if rng.random() < proto["p_random_action"]:
                action = random_action_space.sample()
            else:
                action = np.array(oracle.select_action(ob, info))
                if proto["oracle"] == "markov":
                    action = action + rng.normal(0, noise_std, action.shape)
            action = np.clip(action, -1, 1)
            next_ob, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            if oracle.done:
                segments += 1
                agent_ob, agent_info = env.unwrapped.set_new_target(p_stack=0.0)  # single cube: never stack
                oracle.reset(agent_ob, agent_info)
            rows["observations"].append(ob)
            rows["actions"].append(action)
            rows["terminals"].append(done)
            rows["qpos"].append(info["prev_qpos"])
            rows["qvel"].append(info["prev_qvel"])
            ob = next_ob
    finally:
        np.random.set_state(saved_global)
    return {key: np.array(rows[key], dtype=ALL_KEYS[key][0]) for key in ALL_KEYS}, segments


# ---- a whole dataset -----------------------------------------------------------------------------------


def _run_jobs(cfg: CollectConfig, jobs: list[tuple[str, int]]):
    desc = f"collect {cfg.dataset_type}"
    if cfg.num_workers <= 1:
        env, oracle = _make_env_and_oracle(cfg.dataset_type, cfg.episode_length)
        results = (collect_episode(env, oracle, cfg.dataset_type, cfg.seed, *job) for job in jobs)
        results = list(tqdm(results, total=len(jobs), desc=desc, unit="ep"))
        env.close()
        return results
    # spawn: workers start clean (no inherited MuJoCo/torch state), whatever the parent imported.
    ctx = mp.get_context("spawn")
    with ctx.Pool(
        cfg.num_workers, initializer=_init_worker, initargs=(cfg.dataset_type, cfg.episode_length, cfg.seed)
    ) as pool:
        return list(tqdm(pool.imap(_episode_task, jobs), total=len(jobs), desc=desc, unit="ep"))


def dataset_summary(arrays: dict[str, np.ndarray], segments: list[int] | None = None) -> dict:
    """Numbers for comparing play and noisy: segments/episode, action std, how far and wide the cube goes."""
    bounds = episode_bounds(arrays["terminals"])
    cube = arrays["observations"][:, state_dims("cube_pos")].astype(np.float64) / 10.0  # metres (obs are scaled x10)
    travel = [np.linalg.norm(np.diff(cube[s:e], axis=0), axis=1).sum() for s, e in bounds]
    net = [np.linalg.norm(cube[e - 1] - cube[s]) for s, e in bounds]
    summary = {
        "episodes": len(bounds),
        "rows": len(arrays["terminals"]),
        "action_std": arrays["actions"].astype(np.float64).std(axis=0).round(3).tolist(),
        "cube_travel_m_per_episode": float(np.mean(travel)),
        "cube_net_displacement_m_per_episode": float(np.mean(net)),
        "cube_xyz_std_m": cube.std(axis=0).round(4).tolist(),
        "cube_lifted_fraction": float((cube[:, 2] > 0.04).mean()),
    }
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
    jobs = [("train", i) for i in range(cfg.num_episodes)] + [("val", i) for i in range(cfg.num_val_episodes)]
    with atomic_outputs(outputs, cfg.overwrite, is_regular_file, "a file") as tmps:
        start = time.perf_counter()
        results = _run_jobs(cfg, jobs)
        seconds = time.perf_counter() - start
        splits = {"train": results[: cfg.num_episodes], "val": results[cfg.num_episodes :]}
        summaries = {}
        for split, tmp in zip(("train", "val"), tmps, strict=False):
            arrays = {key: np.concatenate([ep[key] for ep, _ in splits[split]]) for key in ALL_KEYS}
            save_npz(tmp, arrays)
            summaries[split] = dataset_summary(arrays, [seg for _, seg in splits[split]])
    report = {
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
            task=f"cube-single-{cfg.dataset_type}",
            overwrite=cfg.overwrite,
            push_to_hub=cfg.push_to_hub,
        )
        # the datasets' folders are checked before collecting, so a taken --root costs seconds, not the run
        check_outputs_free(output_roots(convert_cfg.repo_id, convert_cfg.root, convert_cfg.val), cfg.overwrite)
    report = collect_dataset(cfg)
    print(json.dumps(report, indent=2))
    if convert_cfg is not None:
        convert_dataset(convert_cfg)


def main() -> None:
    run_cli(CollectConfig, _collect_cli)


if __name__ == "__main__":
    main()
