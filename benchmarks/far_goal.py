"""Go/no-go numbers for a far-goal layer (policies/near_graph, policies/near_landmarks) on one checkpoint.

    python -m benchmarks.far_goal --policy_path=<near_graph folder> --task=puzzle-3x3-play-v0 \\
        --val_root=<data>/lerobot/puzzle-3x3-play-1000ep-val --n_episodes=10 \\
        --out=benchmarks/reports/cpu-1h/far_goal/x.json
    python -m benchmarks.far_goal --dataset_root=<data>/lerobot/puzzle-3x3-play-1000ep \\
        --task=puzzle-3x3-play-v0 --val_root=<...>-val --n_episodes=0 \\
        --out=...   # the graph alone, before any NEaR is trained

1. The graph as a distance: Spearman correlation of its cost-to-go with the true steps between two frames of
   one held-out episode (and the share of such pairs it has no path for).
2. Rollouts on OGBench's five tasks through LeRobot's own ``rollout`` (lerobot-eval's): success, and how often
   NEaR reaches the subgoal it is handed (a subgoal counts as reached when a later call starts in its node),
   NEaR's planning time per replanning call and, apart, the subgoal choice's; also the graph's cost-to-go from
   each episode's start, and how many starts are handed a subgoal at all (none: the layer passes the goal on).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.subgoal_reach import landmark_reach, subgoal_reach


def held_out_pairs(val_root: str, pairs: int = 2000, max_gap: int = 500, seed: int = 0):
    """The held-out dataset's frames (its StateMemory) and ``pairs`` (start, end) frame pairs of one episode,
    end 1..``max_gap`` steps after start: the true steps-to-go a far-goal distance is measured against."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_near.core.state_memory import StateMemory

    memory = StateMemory.from_dataset_meta(
        LeRobotDatasetMetadata(repo_id=f"local/{Path(val_root).name}", root=val_root)
    )
    rng = np.random.default_rng(seed)
    start = rng.integers(0, len(memory.states), pairs)
    gap = rng.integers(1, max_gap + 1, pairs)
    end = np.minimum(start + gap, memory.episode_end.numpy()[start] - 1)
    keep = end > start
    return memory, start[keep], end[keep]


def distance_quality(cost: np.ndarray, steps: np.ndarray, max_gap: int) -> dict:
    """Spearman of a cost-to-go against the true steps (over the pairs it has a finite cost for)."""
    from scipy.stats import spearmanr

    finite = np.isfinite(cost)
    rho = spearmanr(cost[finite], steps[finite]).statistic if finite.sum() > 2 else float("nan")
    return {
        "pairs": int(len(cost)),
        "no_path": float(1 - finite.mean()),
        "spearman": float(rho),
        "max_gap": max_gap,
    }


def graph_spearman(
    policy, pre_stats: dict, val_root: str, pairs: int = 2000, max_gap: int = 500, seed: int = 0
) -> dict:
    from lerobot.utils.constants import OBS_STATE

    from lerobot_near.core.processor import feature_normalizer

    cfg = policy.config
    memory, start, end = held_out_pairs(val_root, pairs, max_gap, seed)
    normalize = feature_normalizer(
        pre_stats, OBS_STATE, cfg.normalization_mapping["STATE"], cfg.state_std_floor
    )
    values = normalize(memory.states)[:, cfg.goal_dims].numpy()
    nodes = policy.graph.node_of(values)
    cost = np.array(
        [policy.graph.to_goal(int(nodes[b]))[0][nodes[a]] for a, b in zip(start, end, strict=True)]
    )
    return distance_quality(cost, end - start, max_gap)


def graph_from_dataset(root: str, cell_radii: float = 1.0):
    """A near_graph policy (untrained NEaR) built on a training dataset, its stats and the build seconds."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_near.policies.near_graph.configuration_near_graph import NEaRGraphConfig

    meta = LeRobotDatasetMetadata(repo_id=f"local/{Path(root).name}", root=root)
    started = time.perf_counter()
    config = NEaRGraphConfig(device="cpu", goal_groups=["objects"], graph_cell_radii=cell_radii)
    policy = make_policy(config, ds_meta=meta)
    return policy, meta.stats, time.perf_counter() - started


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy_path", default=None, help="a near_graph or near_landmarks checkpoint folder")
    p.add_argument(
        "--dataset_root", default=None, help="instead: build the graph from this training dataset alone"
    )
    p.add_argument("--task", required=True, help="OGBench env, e.g. puzzle-3x3-play-v0")
    p.add_argument(
        "--graph_cell_radii", type=float, default=1.0, help="with --dataset_root: grid cell, in success radii"
    )
    p.add_argument(
        "--val_root", default=None, help="the held-out split (LeRobotDataset folder) for the distance check"
    )
    p.add_argument("--n_episodes", type=int, default=10, help="per task")
    p.add_argument("--batch_size", type=int, default=5)
    p.add_argument("--task_ids", default="1,2,3,4,5")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument(
        "--policy_overrides",
        default="",
        help="comma-separated field=value (json values), e.g. graph_reach_steps=60",
    )
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    from lerobot.envs import make_env_pre_post_processors
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.scripts.lerobot_eval import rollout
    from lerobot.utils.random_utils import set_seed

    import lerobot_near  # noqa: F401
    from lerobot_near.core.checkpoints import checkpoint_state_stats
    from lerobot_near.envs import OGBenchEnvConfig
    from lerobot_near.policies.near_graph.graph import GOAL

    if (args.policy_path is None) == (args.dataset_root is None):
        p.error("give one of --policy_path (a near_graph checkpoint) or --dataset_root (the graph alone)")
    if args.dataset_root:
        policy, stats, build_s = graph_from_dataset(args.dataset_root, args.graph_cell_radii)
        result = {
            "dataset_root": args.dataset_root,
            "graph_cell_radii": args.graph_cell_radii,
            "task": args.task,
            "graph_build_s": build_s,
            "graph": {
                "nodes": policy.config.graph_built.num_nodes,
                "edges": policy.config.graph_built.num_edges,
            },
        }
        if args.val_root:
            result["distance"] = graph_spearman(policy, stats, args.val_root)
        return write_result(result, args.out)
    from lerobot_near.core.checkpoints import load_policy

    policy = load_policy(None, args.policy_path).eval()
    landmarks = policy.name == "near_landmarks"
    for item in filter(None, args.policy_overrides.split(",")):
        key, value = item.split("=", 1)
        setattr(policy.config, key, json.loads(value))
    pre, post = make_pre_post_processors(policy.config, pretrained_path=args.policy_path)
    result = {
        "policy_path": args.policy_path,
        "task": args.task,
        "overrides": args.policy_overrides,
        "machine": {"cpu": platform.processor() or _cpu_model(), "threads": torch.get_num_threads()},
    }
    if landmarks:
        cfg = policy.config
        stats = checkpoint_state_stats(args.policy_path, cfg)["observation.state"]
        tolerance = torch.tensor(cfg.distance_goal_tolerance) / (
            stats["std"][cfg.goal_dims] + cfg.state_std_floor
        )
        marks = policy.landmark_states[:, cfg.goal_dims]
        result["landmarks"] = {
            "landmarks": cfg.landmarks_built.num_landmarks,
            "neighbors": cfg.landmark_neighbors,
            "min_gain": cfg.landmark_min_gain,
            "reach_steps": cfg.landmark_reach_steps,
        }
    else:
        result["graph"] = {
            "nodes": policy.config.graph_built.num_nodes,
            "edges": policy.config.graph_built.num_edges,
            "reach_steps": policy.config.graph_reach_steps,
            "min_dwell": policy.config.graph_min_dwell,
        }
    sub_key = "subgoal_landmark" if landmarks else "subgoal_node"
    if args.val_root and not landmarks:
        result["distance"] = graph_spearman(
            policy, checkpoint_state_stats(args.policy_path, policy.config), args.val_root
        )
        print("distance", result["distance"], flush=True)
    if args.n_episodes == 0:  # the distance alone
        return write_result(result, args.out)

    plan_s, choose_s = [], []
    make_plan, choose = policy._make_plan, policy.planning_goal

    def timed(fn, sink):
        def wrapper(*a, **k):
            t = time.perf_counter()
            out = fn(*a, **k)
            sink.append(time.perf_counter() - t)
            return out

        return wrapper

    policy._make_plan, policy.planning_goal = timed(make_plan, plan_s), timed(choose, choose_s)
    task_ids = [int(t) for t in args.task_ids.split(",")]
    env_cfg = OGBenchEnvConfig(task=args.task, task_ids=task_ids, render_goal=False, video=False)
    env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=policy.config)
    per_task, started = {}, time.perf_counter()
    for _, tasks in env_cfg.create_envs(n_envs=args.batch_size, use_async_envs=False).items():
        for task_id, env in tasks.items():
            stats = {"success": [], "handed": 0, "reached": 0, "length": [], "start_cost": [], "far_start": 0}
            for first in range(0, args.n_episodes, args.batch_size):
                seeds = [args.seed + first + i for i in range(args.batch_size)]
                set_seed(seeds[0])
                with torch.no_grad():
                    out = rollout(env, policy, env_pre, env_post, pre, post, seeds=seeds)
                done = out["done"]
                for row in range(min(args.batch_size, args.n_episodes - first)):
                    steps = int(done[row].float().argmax()) + 1 if done[row].any() else int(done.shape[1])
                    n_calls = sum(1 for c in policy.plan_log if c["step"] < steps)
                    if landmarks:
                        h, r = landmark_reach(policy.plan_log, row, n_calls, marks, tolerance)
                    else:
                        h, r = subgoal_reach(policy.plan_log, row, n_calls, policy.graph.cells)
                    stats["handed"] += h
                    stats["reached"] += r
                    start = policy.plan_log[0]  # the episode's first call (the batch starts together)
                    stats["start_cost"].append(float(start["cost_to_go"][row]))
                    stats["far_start"] += int(start[sub_key][row] != GOAL)
                    stats["success"].append(bool(out["success"][row].any()))
                    stats["length"].append(steps)
            env.close()
            per_task[int(task_id)] = {
                "success": 100 * float(np.mean(stats["success"])),
                "episodes": len(stats["success"]),
                "subgoals_handed": stats["handed"],
                "subgoal_reach_rate": stats["reached"] / stats["handed"] if stats["handed"] else None,
                "median_length": float(np.median(stats["length"])),
                "start_cost_to_go_median": float(np.median(stats["start_cost"])),
                "start_cost_to_go_max": float(np.max(stats["start_cost"])),
                "starts_handed_a_subgoal": stats["far_start"],
            }
            print(task_id, per_task[int(task_id)], flush=True)
    handed = sum(t["subgoals_handed"] for t in per_task.values())
    reached = sum((t["subgoal_reach_rate"] or 0) * t["subgoals_handed"] for t in per_task.values())
    result.update(
        per_task=per_task,
        overall=float(np.mean([t["success"] for t in per_task.values()])),
        subgoal_reach_rate=reached / handed if handed else None,
        eval_s=time.perf_counter() - started,
        plan_ms_per_call=1000 * float(np.mean(plan_s)) if plan_s else None,
        subgoal_ms_per_call=1000 * float(np.mean(choose_s)) if choose_s else None,
        batch_size=args.batch_size,
    )
    return write_result(result, args.out)


def write_result(result: dict, out: str) -> dict:
    """``result`` as JSON at ``out`` (folders made), and on stdout without its per-task rows."""
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k != "per_task"}))
    return result


def _cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return "unknown"


if __name__ == "__main__":
    main()
