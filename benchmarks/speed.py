"""NEaR speed figures: training step time and samples/s, planning latency per replanning call and per env step.

    python benchmarks/speed.py                       # default config, batch 256
    python benchmarks/speed.py --batch_size=64 --policy.horizon=12 ...

Synthetic states stand in for the dataset (speed does not depend on their values); the data-loading share of
a real run is measured from lerobot-train's own `data_s` / `updt_s` log (see benchmarks/README.md).
"""

from __future__ import annotations

import argparse
import json
import resource
import time

import numpy as np
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_near.configuration_near import OBS_GOAL, NEaRConfig
from lerobot_near.modeling_near import NEaRPolicy
from lerobot_near.state_memory import StateMemory


def build_policy(overrides: dict, device: str) -> NEaRPolicy:
    cfg = NEaRConfig(device=device, **overrides)
    cfg.input_features = {OBS_STATE: PolicyFeature(FeatureType.STATE, (28,))}
    cfg.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (5,))}
    policy = NEaRPolicy(cfg).to(device)
    rng = np.random.default_rng(0)
    policy.memory = StateMemory.from_episodes([rng.normal(size=(1001, 28)).astype(np.float32) for _ in range(20)])
    return policy


def time_training(policy: NEaRPolicy, batch_size: int, steps: int, warmup: int, device: str) -> dict:
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=3e-4)
    policy.train()
    valid = torch.nonzero(policy.memory.steps_to_episode_end(torch.arange(len(policy.memory))) >= policy.config.drop_n_last_frames)[:, 0]
    times = []
    for i in range(warmup + steps):
        index = valid[torch.randint(len(valid), (batch_size,))]
        batch = {OBS_STATE: policy.memory.states[index].to(device), ACTION: torch.rand(batch_size, 5, device=device) * 2 - 1, "index": index.to(device)}
        if device == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        loss, _ = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        opt.step()
        if device == "cuda":
            torch.cuda.synchronize()
        if i >= warmup:
            times.append(time.perf_counter() - t)
    s = float(np.median(times))
    out = {"train_s_per_step": s, "train_samples_per_s": batch_size / s, "batch_size": batch_size}
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if device == "cuda":
        out["peak_gpu_mb"] = torch.cuda.max_memory_allocated() / 2**20
    return out


def time_planning(policy: NEaRPolicy, env_steps: int, n_envs: int, device: str) -> dict:
    policy.eval()
    policy.reset()
    obs = {OBS_STATE: torch.randn(n_envs, 28, device=device), OBS_GOAL: torch.randn(n_envs, 28, device=device)}
    plan_times, step_times = [], []
    with torch.inference_mode():
        for _ in range(env_steps):
            replans = len(policy.plan_log)
            t = time.perf_counter()
            policy.select_action(obs)
            if device == "cuda":
                torch.cuda.synchronize()
            dt = time.perf_counter() - t
            (plan_times if len(policy.plan_log) > replans else step_times).append(dt)
    k = policy.config.n_action_steps
    per_plan, per_follow = float(np.median(plan_times[1:])), float(np.median(step_times))
    return {
        "plan_ms_per_call": 1000 * per_plan,
        "ms_per_env_step": 1000 * (per_plan + (k - 1) * per_follow) / k,
        "follow_ms_per_step": 1000 * per_follow,
        "candidates": len(policy.config.planning_goal_indices) * policy.config.samples_per_candidate,
        "inference_refine_steps": policy.config.num_inference_refine_steps,
        "n_envs": n_envs,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch_size", type=int, default=256)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--env_steps", type=int, default=80)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    args, rest = p.parse_known_args()
    overrides = {}
    for item in rest:  # --policy.<field>=<json value>
        key, _, value = item.removeprefix("--policy.").partition("=")
        overrides[key] = json.loads(value) if value[:1] in "[{0123456789-" or value in ("true", "false") else value
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    policy = build_policy(overrides, args.device)
    result = {"device": args.device, "torch_threads": torch.get_num_threads(), "overrides": overrides}
    result.update(time_training(policy, args.batch_size, args.steps, args.warmup, args.device))
    result.update(time_planning(policy, args.env_steps, 1, args.device))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
