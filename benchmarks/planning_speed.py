"""Planning latency: ms per replanning call and per env step, on synthetic states or on a trained
checkpoint's own task starts (``python -m benchmarks.speed --planning_only``)."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np
import torch
from lerobot.utils.constants import OBS_STATE

from lerobot_near.core.constants import OBS_GOAL
from lerobot_near.policies.near.modeling_near import NEaRPolicy


def autocast(device: str, use_amp: bool):
    """bf16 autocast as lerobot-train (through Accelerate) and lerobot-eval apply it with --policy.use_amp."""
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=use_amp)


def time_planning(
    policy: NEaRPolicy,
    env_steps: int,
    n_envs: int,
    device: str,
    use_amp: bool = False,
    observations: list[dict] | None = None,
) -> dict:
    """Median ms per replanning call and per env step, the observation held fixed; ``observations`` (already
    normalized) are taken in turn, ``env_steps`` each, the policy reset between them."""
    policy.eval()
    dims = policy.config.state_dim
    observations = observations or [
        {
            OBS_STATE: torch.randn(n_envs, dims, device=device),
            OBS_GOAL: torch.randn(n_envs, dims, device=device),
        }
    ]
    plan_times, step_times = [], []
    with torch.inference_mode(), autocast(device, use_amp):
        for obs in observations:
            policy.reset()
            for step in range(env_steps):
                replans = len(policy.plan_log)
                t = time.perf_counter()
                policy.select_action(obs)
                if device == "cuda":
                    torch.cuda.synchronize()
                dt = time.perf_counter() - t
                if len(policy.plan_log) == replans:
                    step_times.append(dt)
                elif step > 0:  # an episode's first plan is not timed (see below)
                    plan_times.append(dt)
    cfg = policy.config
    k = cfg.n_action_steps
    # the first plan of an episode is not timed: with a warm start, the later ones refine fewer candidates
    candidates = (
        cfg.warm_start_goal_offsets if cfg.warm_start_alpha is not None else cfg.planning_goal_indices
    )
    per_plan, per_follow = float(np.median(plan_times)), float(np.median(step_times))
    return {
        "plan_ms_per_call": 1000 * per_plan,
        "ms_per_env_step": 1000 * (per_plan + (k - 1) * per_follow) / k,
        "follow_ms_per_step": 1000 * per_follow,
        "candidates": len(candidates) * cfg.samples_per_candidate,
        "inference_refine_steps": cfg.num_inference_refine_steps,
        "n_envs": n_envs,
    }


def load_for_planning(policy_path: str, overrides: dict, device: str) -> tuple:
    """A trained checkpoint (its config with ``overrides``) and its env's five task starts, normalized by
    its own preprocessor."""
    import dataclasses
    import sys

    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    from lerobot_near.core.checkpoints import load_policy
    from lerobot_near.tools.release import env_task_of, golden_observations

    config = dataclasses.replace(PreTrainedConfig.from_pretrained(policy_path), device=device, **overrides)
    with contextlib.redirect_stdout(sys.stderr):  # LeRobot prints as it loads: stdout stays the JSON alone
        policy = load_policy(get_policy_class(config.type), policy_path, config=config).to(device)
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=policy_path)
    observations = [
        pre({OBS_STATE: torch.tensor([ob["state"]]), OBS_GOAL: torch.tensor([ob["goal"]])})
        for ob in golden_observations(env_task_of(Path(policy_path)))
    ]
    return policy, [{k: o[k] for k in (OBS_STATE, OBS_GOAL)} for o in observations]
