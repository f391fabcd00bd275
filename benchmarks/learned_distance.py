"""Go/no-go for a learned far-goal distance over full states (arm included), against the true steps between
two frames of one held-out episode (``far_goal.held_out_pairs``, the pairs the grid graph's numbers use).

    python -m benchmarks.learned_distance --policy_path=<gciql or near_landmarks checkpoint> \\
        --val_root=<data>/lerobot/cube-double-play-1000ep-val --out=benchmarks/reports/cpu-1h/far_goal/x.json

* a ``gciql`` value V(s, g): with OGBench's reward (-1 a step until the goal) and discount gamma, a value that
  has learnt the data's shortest paths is V = -(1 - gamma^d) / (1 - gamma) at d steps, so
  d = log(1 + (1 - gamma) V) / log(gamma); Spearman is rank-based, so the ranking of -V is what counts;
* a ``near_landmarks`` distance d(s, g) (in steps), with the end frame as a state goal and as an object goal
  (its goal dims only, as OGBench's goals: the cost the layer plans with).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from benchmarks.far_goal import distance_quality, held_out_pairs, write_result

GAP_BUCKETS = ((0, 25), (25, 50), (50, 100), (100, 200), (200, 300), (300, 500))


def value_steps(value: np.ndarray, discount: float) -> np.ndarray:
    """V(s, g) -> the steps-to-go it implies under the -1-a-step reward (inf where V is below its floor)."""
    gamma_d = 1.0 + (1.0 - discount) * value  # gamma^d
    with np.errstate(divide="ignore", invalid="ignore"):
        steps = np.log(gamma_d) / np.log(discount)
    return np.where(gamma_d > 0, np.maximum(steps, 0.0), np.inf)


@torch.no_grad()
def pair_values(policy, normalize, states: torch.Tensor, start, end, batch: int = 4096) -> np.ndarray:
    """V(s_start, s_end) for each pair, in the policy's normalized units (the goal is the full end state)."""
    x = normalize(states)
    out = []
    for i in range(0, len(start), batch):
        a, b = torch.as_tensor(start[i : i + batch]), torch.as_tensor(end[i : i + batch])
        out.append(policy.value(x[a], x[b]).float().numpy())
    return np.concatenate(out)


def implied_by_gap(steps: np.ndarray, gaps: np.ndarray) -> dict:
    """The implied steps against the true ones, by gap bucket: [median implied, pairs]."""
    implied = {}
    for lo, hi in GAP_BUCKETS:
        bucket = (gaps > lo) & (gaps <= hi)
        if bucket.any():
            implied[f"{lo}-{hi}"] = [float(np.median(steps[bucket])), int(bucket.sum())]
    return implied


def quality(cost: np.ndarray, gaps: np.ndarray, max_gap: int) -> dict:
    near = gaps <= 200
    return {
        "distance": distance_quality(cost, gaps, max_gap),
        "distance_within_200": distance_quality(cost[near], gaps[near], 200),
        "implied_steps_by_gap": implied_by_gap(cost, gaps),
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy_path", required=True, help="a gciql or near_landmarks checkpoint")
    p.add_argument("--val_root", required=True, help="the held-out LeRobotDataset (…-val)")
    p.add_argument("--pairs", type=int, default=2000)
    p.add_argument("--max_gap", type=int, default=500)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    from lerobot.utils.constants import OBS_STATE

    from lerobot_near.core.checkpoints import checkpoint_state_stats, load_policy
    from lerobot_near.core.processor import feature_normalizer

    policy = load_policy(None, args.policy_path).eval()
    if not (hasattr(policy, "value") or hasattr(policy, "distance")):
        p.error(
            f"{args.policy_path} is a {policy.name!r} checkpoint with neither a value V(s, g) nor a distance "
            "d(s, g): give a gciql or near_landmarks one"
        )
    cfg = policy.config
    stats = checkpoint_state_stats(args.policy_path, cfg)
    normalize = feature_normalizer(stats, OBS_STATE, cfg.normalization_mapping["STATE"], cfg.state_std_floor)
    memory, start, end = held_out_pairs(args.val_root, args.pairs, args.max_gap)
    gaps = end - start
    result = {"policy_path": args.policy_path, "val_root": args.val_root, "threads": args.threads}
    if hasattr(policy, "value"):
        value = pair_values(policy, normalize, memory.states, start, end)
        result.update(quality(value_steps(value, cfg.discount), gaps, args.max_gap))
        # the ranking of -V (finite where the implied steps are not)
        result["distance"] = distance_quality(-value, gaps, args.max_gap)
        result["distance_within_200"] = distance_quality(-value[gaps <= 200], gaps[gaps <= 200], 200)
        return write_result(result, args.out)
    x = normalize(memory.states)
    s, g = x[torch.as_tensor(start)], x[torch.as_tensor(end)]
    with torch.no_grad():
        result["state_goal"] = quality(policy.distance(s, g, objects_only=False).numpy(), gaps, args.max_gap)
        result["object_goal"] = quality(policy.distance(s, g, objects_only=True).numpy(), gaps, args.max_gap)
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
