"""The steps OGBench's scripted oracles take on a cube env's five evaluation tasks: the practical limit that a
far-goal layer's start cost-to-go is read against (the learned-distance issue's go/no-go).

Evaluation mode hides the oracles' privileged target, so a sequencer hands it one cube and its goal at a
time: a cube whose goal spot is free (and, for a stack, whose base is already in place), bottom layers
first; when none is free (a swap), a blocking cube goes to the free table spot farthest from every cube and
goal. Noise-free oracles, OGBench's own classes: the Markov one of the noisy data and the plan one of play.

    python -m benchmarks.oracle_steps --task=cube-double-play-v0 --n_episodes=10 --seed=1000 \
        --out=benchmarks/reports/cpu-1h/far_goal/oracle_steps_cube-double.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

SUCCESS_RADIUS = 0.04  # OGBench's cube success test: within 4 cm in 3-D
BASE_RADIUS = 0.02  # a cube stands on another when their centres are this close in x-y (OGBench's own test)


def cube_targets(u) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) cube positions and (N, 3) their goals in the env's present task."""
    n = u._num_cubes
    pos = np.array([u._data.joint(f"object_joint_{i}").qpos[:3] for i in range(n)])
    goals = np.array([u._data.mocap_pos[u._cube_target_mocap_ids[i]] for i in range(n)])
    return pos, goals


def next_move(pos: np.ndarray, goals: np.ndarray, table: np.ndarray) -> tuple[int, np.ndarray] | None:
    """The next (cube, target) for the oracle, or None when every cube is at its goal. ``table``: candidate
    free spots (M, 3) for a cube moved out of the way."""
    placed = np.linalg.norm(pos - goals, axis=1) <= SUCCESS_RADIUS
    if placed.all():
        return None

    def apart(a, b):  # (N, N) x-y distance from a's row j to b's row i
        return np.linalg.norm(a[:, None, :2] - b[None, :, :2], axis=2)

    other = ~np.eye(len(pos), dtype=bool)
    # cube i is covered when another cube stands on it
    covered = (other & (apart(pos, pos) < BASE_RADIUS) & (pos[:, None, 2] > pos[None, :, 2] + 0.01)).any(0)
    on_goal = other & (apart(pos, goals) < 2 * BASE_RADIUS)  # cube j stands on (or by) cube i's goal spot
    in_the_way = on_goal & ((pos[:, None, 2] >= goals[None, :, 2] - 0.01) | ~placed[:, None])
    stacked = goals[:, 2] > 0.03  # a stacked goal needs its base placed first
    base_placed = (other & (apart(goals, goals) < BASE_RADIUS) & placed[:, None]).any(0)
    pending = ~placed & ~covered
    ready = np.flatnonzero(pending & ~in_the_way.any(0) & (~stacked | base_placed))
    if len(ready):
        first = int(ready[np.argmin(goals[ready, 2])])  # bottom layers first
        return first, goals[first]
    # blocked (a swap, or a cube on another's spot): the blocking top cube goes to the freest table spot
    blocking = np.flatnonzero(~covered & (on_goal & ~placed[None, :]).any(1))
    mover = int(blocking[0]) if len(blocking) else int(np.flatnonzero(pending)[0])
    others = np.concatenate([np.delete(pos, mover, 0), goals])
    clearance = np.min(np.linalg.norm(table[:, None, :2] - others[None, :, :2], axis=2), axis=1)
    return mover, table[int(np.argmax(clearance))]


def run_episode(env, oracle, task_id: int, seed: int, max_steps: int, table: np.ndarray) -> int | None:
    """Env steps until OGBench's success with the oracle sequenced as above; None if not within max_steps."""
    u = env.unwrapped
    np.random.seed(seed)  # the oracles draw their keyframes and final poses from the global generator
    ob, info = env.reset(seed=seed, options=dict(task_id=task_id))
    target, steps = None, 0
    while steps < max_steps:
        if target is None or oracle.done:
            move = next_move(*cube_targets(u), table)
            if move is None:
                return steps
            target = move
            oracle.reset(ob, _with_target(info, *target))
        ob, _, _, _, info = env.step(oracle.select_action(ob, _with_target(info, *target)))
        steps += 1
        if info.get("success"):
            return steps
    return None


def _with_target(info: dict, cube: int, target: np.ndarray) -> dict:
    """``info`` with the privileged target that data-collection mode would give the oracle."""
    return {
        **info,
        "privileged/target_task": "cube",
        "privileged/target_block": cube,
        "privileged/target_block_pos": np.asarray(target, dtype=float),
        "privileged/target_block_yaw": np.zeros(1),
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="cube-double-play-v0", help="an OGBench cube env")
    p.add_argument("--n_episodes", type=int, default=10, help="per task")
    p.add_argument("--seed", type=int, default=1000, help="episode i of a task resets with seed + i")
    p.add_argument("--max_steps", type=int, default=None, help="default: the env's episode length")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    from ogbench.manipspace.oracles.markov.cube_markov import CubeMarkovOracle
    from ogbench.manipspace.oracles.plan.cube_plan import CubePlanOracle

    from lerobot_near.envs.names import resolve_task
    from lerobot_near.envs.ogbench import make_ogbench

    task = resolve_task(args.task)
    if not task.env_id.startswith("cube-"):
        p.error(f"--task={args.task}: the sequencer knows cube envs only (cube-single/double/triple/...)")
    env = make_ogbench(task)
    max_steps = args.max_steps or int(env.spec.max_episode_steps)
    xs, ys = np.meshgrid(np.linspace(0.3, 0.55, 6), np.linspace(-0.3, 0.3, 13))
    table = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.02)], axis=1)
    oracles = {
        "markov (noisy's expert, no noise)": CubeMarkovOracle(env=env, min_norm=0.4),
        "plan (play's expert, no noise)": CubePlanOracle(env=env, noise=0.0, noise_smoothing=0.5),
    }
    result, started = {"task": args.task, "n_episodes": args.n_episodes, "max_steps": max_steps}, time.time()
    for name, oracle in oracles.items():
        per_task = {}
        for task_id in range(1, 6):
            steps = [
                run_episode(env, oracle, task_id, args.seed + i, max_steps, table)
                for i in range(args.n_episodes)
            ]
            done = [s for s in steps if s is not None]
            per_task[task_id] = {
                "success": 100 * len(done) / len(steps),
                "median_steps": float(np.median(done)) if done else None,
                "steps": steps,
            }
            print(name, task_id, per_task[task_id]["success"], per_task[task_id]["median_steps"], flush=True)
        result[name] = per_task
    result["seconds"] = time.time() - started
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
