"""Go/no-go for a learned far-goal distance: a goal-conditioned value V(s, g) over full states (arm included)
read as a cost-to-go, against the true steps between two frames of one held-out episode.

    python -m benchmarks.learned_distance --policy_path=<gciql checkpoint> \\
        --val_root=<data>/lerobot/cube-double-play-1000ep-val --out=benchmarks/reports/cpu-1h/far_goal/x.json

With OGBench's reward (-1 a step until the goal) and discount gamma, a value that has learnt the data's
shortest paths is V = -(1 - gamma^d) / (1 - gamma) at d steps, so d = log(1 + (1 - gamma) V) / log(gamma);
Spearman is rank-based, so the ranking of -V is what counts, and d is given in steps beside it. The same
pairs (``far_goal.held_out_pairs``) measure the grid graph's cost-to-go (``benchmarks.far_goal``).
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


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy_path", required=True, help="a checkpoint whose policy has value(state, goal)")
    p.add_argument("--val_root", required=True, help="the held-out LeRobotDataset (…-val)")
    p.add_argument("--pairs", type=int, default=2000)
    p.add_argument("--max_gap", type=int, default=500)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    from lerobot.utils.constants import OBS_STATE

    from lerobot_near.core.checkpoints import load_policy
    from lerobot_near.core.processor import feature_normalizer
    from lerobot_near.tools.build_graph import checkpoint_state_stats

    policy = load_policy(None, args.policy_path).eval()
    if not hasattr(policy, "value"):
        p.error(
            f"{args.policy_path} is a {policy.name!r} checkpoint without a value V(s, g): give a gciql one"
        )
    cfg = policy.config
    stats = checkpoint_state_stats(args.policy_path, cfg)
    normalize = feature_normalizer(stats, OBS_STATE, cfg.normalization_mapping["STATE"], cfg.state_std_floor)
    memory, start, end = held_out_pairs(args.val_root, args.pairs, args.max_gap)
    value = pair_values(policy, normalize, memory.states, start, end)
    steps, gaps = value_steps(value, cfg.discount), end - start
    implied = {}  # the implied steps against the true ones, by gap bucket: [median implied, pairs]
    for lo, hi in GAP_BUCKETS:
        bucket = (gaps > lo) & (gaps <= hi)
        if bucket.any():
            implied[f"{lo}-{hi}"] = [float(np.median(steps[bucket])), int(bucket.sum())]
    near = gaps <= 200
    result = {
        "policy_path": args.policy_path,
        "val_root": args.val_root,
        "distance": distance_quality(-value, gaps, args.max_gap),
        "distance_within_200": distance_quality(-value[near], gaps[near], 200),
        "implied_steps_by_gap": implied,
    }
    return write_result(result, args.out)


if __name__ == "__main__":
    main()
