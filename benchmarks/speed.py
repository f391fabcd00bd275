"""NEaR's speed: training step time and samples/s, planning latency per replanning call and per env step.

    python -m benchmarks.speed                       # default config, batch 256
    python -m benchmarks.speed --batch_size=64 --policy.horizon=12 ...
    python -m benchmarks.speed --threads=1 --batch_size=64 --steps=30 --interleave=autograd,analytic,compiled
    python -m benchmarks.speed --threads=1 --planning_only --policy_path=pretrained/near-cube-single-play \
        --policy.candidate_goal_indices=[3,5,7,9,11,13,15]      # a checkpoint's planning, at its env's states

Synthetic states stand in for the dataset (speed does not depend on their values); the data-loading share of
a real run is measured from lerobot-train's own `data_s` / `updt_s` log (see benchmarks/README.md). With
``--policy_path`` the planning of a trained checkpoint (``near`` or ``near_graph``, with any ``--policy.*``
inference override) is timed from its env's five task starts instead; ``lerobot-near-release
--planning_path=<that output>`` puts the numbers on the model card.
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

from benchmarks.flops import count_flops, matmul_peak_gflops, matmul_shape_rates
from benchmarks.planning_speed import autocast, load_for_planning, time_planning
from lerobot_near.core.state_memory import StateMemory
from lerobot_near.policies.near.configuration_near import NEaRConfig
from lerobot_near.policies.near.modeling_near import NEaRPolicy


def build_policy(overrides: dict, device: str) -> NEaRPolicy:
    cfg = NEaRConfig(device=device, **overrides)
    cfg.input_features = {OBS_STATE: PolicyFeature(FeatureType.STATE, (28,))}
    cfg.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (5,))}
    policy = NEaRPolicy(cfg).to(device)
    rng = np.random.default_rng(0)
    policy.memory = StateMemory.from_episodes(
        [rng.normal(size=(1001, 28)).astype(np.float32) for _ in range(20)]
    )
    return policy


def training_batch(policy: NEaRPolicy, batch_size: int, device: str) -> dict:
    memory = policy.memory
    valid = torch.nonzero(
        memory.steps_to_episode_end(torch.arange(len(memory))) >= policy.config.drop_n_last_frames
    )[:, 0]
    index = valid[torch.randint(len(valid), (batch_size,))]
    return {
        OBS_STATE: memory.states[index].to(device),
        ACTION: torch.rand(batch_size, 5, device=device) * 2 - 1,
        "index": index.to(device),
    }


def count_training_flops(policy: NEaRPolicy, batch_size: int, device: str, use_amp: bool) -> float:
    """FLOPs of one training step (forward, the refinement's second-order autograd, backward)."""
    policy.train()
    batch = training_batch(policy, batch_size, device)

    def step():
        with autocast(device, use_amp):
            loss, _ = policy.forward(batch)
        loss.backward()

    total = count_flops(step)
    policy.zero_grad()
    return total


def training_step(policy: NEaRPolicy, opt, batch_size: int, device: str, use_amp: bool) -> None:
    """One step as lerobot-train runs it: forward (the refinement's second-order autograd inside), backward,
    clipping, the optimizer."""
    batch = training_batch(policy, batch_size, device)
    with autocast(device, use_amp):
        loss, _ = policy.forward(batch)
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
    opt.step()


def step_times(policy: NEaRPolicy, opt, n: int, batch_size: int, device: str, use_amp: bool) -> list[float]:
    """Wall-clock seconds of each of ``n`` training steps (synchronised on a GPU)."""
    times = []
    for _ in range(n):
        if device == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        training_step(policy, opt, batch_size, device, use_amp)
        if device == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t)
    return times


def time_training(
    policy: NEaRPolicy, batch_size: int, steps: int, warmup: int, device: str, use_amp: bool = False
) -> dict:
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=3e-4)
    policy.train()
    s = float(np.median(step_times(policy, opt, warmup + steps, batch_size, device, use_amp)[warmup:]))
    out = {"train_s_per_step": s, "train_samples_per_s": batch_size / s, "batch_size": batch_size}
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if device == "cuda":
        out["peak_gpu_mb"] = torch.cuda.max_memory_allocated() / 2**20
    return out


def interleaved_training(
    policy: NEaRPolicy, modes: list[str], batch_size: int, rounds: int, device: str, use_amp: bool
) -> dict:
    """s/step of each ``energy_grad`` mode, timed in alternating blocks of 5 steps in one process, so that a
    neighbour's changing load weighs on every mode alike (after 3 warm-up steps each, which compile)."""
    opt = torch.optim.AdamW(policy.get_optim_params(), lr=3e-4)
    policy.train()
    times = {m: [] for m in modes}
    for block in range(rounds + 1):
        for m in modes:
            policy.config.energy_grad = m
            measured = step_times(policy, opt, 5 if block else 3, batch_size, device, use_amp)
            times[m] += measured if block else []
    return {
        "interleaved_s_per_step": {m: float(np.median(v)) for m, v in times.items()},
        "interleaved_rounds": rounds,
    }


def profile_training(
    policy: NEaRPolicy, batch_size: int, steps: int, device: str, use_amp: bool, top: int = 15
) -> dict:
    """Where a training step's time goes: torch.profiler's self time per op over ``steps`` steps (after one
    warm-up step), and, for every matmul shape the step runs, its achieved GFLOP/s inside the step against the
    same matmul timed alone (the peak at the step's own shapes)."""
    from torch.profiler import ProfilerActivity, profile

    opt = torch.optim.AdamW(policy.get_optim_params(), lr=3e-4)
    policy.train()
    training_step(policy, opt, batch_size, device, use_amp)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        for _ in range(steps):
            training_step(policy, opt, batch_size, device, use_amp)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    ops = sorted(events, key=lambda e: -e.self_cpu_time_total)[:top]
    table = [
        {
            "op": e.key,
            "share": e.self_cpu_time_total / total,
            "calls_per_step": e.count / steps,
            "ms_per_step": e.self_cpu_time_total / 1e3 / steps,
        }
        for e in ops
    ]
    dtype = torch.bfloat16 if use_amp else torch.float32
    shapes = matmul_shape_rates(prof, total, dtype, device)[:top]
    return {"profile_ops": table, "profile_matmul_shapes": shapes, "profile_steps": steps}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch_size", type=int, default=256)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--env_steps", type=int, default=80)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    p.add_argument(
        "--use_amp",
        action="store_true",
        help="bf16 autocast (pays off only with native bf16: avx512_bf16/amx)",
    )
    p.add_argument(
        "--flops", action="store_true", help="also count the training step's FLOPs against the matmul peak"
    )
    p.add_argument(
        "--interleave",
        default="",
        help="comma-separated energy_grad modes (autograd,analytic,compiled) "
        "to time against each other in alternating blocks of one process, instead of the plain timing",
    )
    p.add_argument(
        "--planning_only",
        action="store_true",
        help="time only the replanning calls (e.g. of inference "
        "settings: --policy.num_inference_refine_steps=1 --policy.warm_start_alpha=0.5)",
    )
    p.add_argument(
        "--policy_path",
        default=None,
        help="with --planning_only: time this trained checkpoint's planning (near or near_graph) from its "
        "env's task starts, --policy.* overriding its inference settings",
    )
    p.add_argument(
        "--profile",
        action="store_true",
        help="also profile the training step: time per op, and each "
        "matmul shape's GFLOP/s in the step against the same matmul alone",
    )
    p.add_argument(
        "--matmul_peak_only",
        action="store_true",
        help="time only the 1024² matmul of the dtype (fp32, "
        "bf16 with --use_amp): the core's rate now, which the benchmark records with each calibration",
    )
    args, rest = p.parse_known_args()
    overrides = {}
    for item in rest:  # --policy.<field>=<json value>
        key, _, value = item.removeprefix("--policy.").partition("=")
        overrides[key] = (
            json.loads(value) if value[:1] in "[{0123456789-" or value in ("true", "false") else value
        )
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.matmul_peak_only:
        dtype = torch.bfloat16 if args.use_amp else torch.float32
        peak = matmul_peak_gflops(args.device, dtype, reps=20)
        print(
            json.dumps(
                {"matmul_peak_gflops": peak, "dtype": str(dtype), "torch_threads": torch.get_num_threads()}
            )
        )
        return
    if args.policy_path and not args.planning_only:
        p.error("--policy_path times a checkpoint's planning: add --planning_only")
    torch.manual_seed(0)
    policy = None if args.policy_path else build_policy(overrides, args.device)
    result = {
        "device": args.device,
        "torch_threads": torch.get_num_threads(),
        "use_amp": args.use_amp,
        "overrides": overrides,
    }
    if args.interleave:
        rounds = max(args.steps // 5, 1)
        result.update(
            interleaved_training(
                policy, args.interleave.split(","), args.batch_size, rounds, args.device, args.use_amp
            )
        )
        print(json.dumps(result, indent=1))
        return
    if args.planning_only:
        observations = None
        if args.policy_path:
            from lerobot_near.hardware import machine_info

            policy, observations = load_for_planning(args.policy_path, overrides, args.device)
            result.update(policy_path=args.policy_path, policy_type=policy.name, machine=machine_info())
        result.update(time_planning(policy, args.env_steps, 1, args.device, args.use_amp, observations))
        print(json.dumps(result, indent=1))
        return
    result.update(time_training(policy, args.batch_size, args.steps, args.warmup, args.device, args.use_amp))
    result.update(time_planning(policy, args.env_steps, 1, args.device, args.use_amp))
    if args.flops:
        flops = count_training_flops(policy, args.batch_size, args.device, args.use_amp)
        peak = matmul_peak_gflops(args.device, torch.bfloat16 if args.use_amp else torch.float32)
        achieved = flops / result["train_s_per_step"] / 1e9
        result.update(
            train_gflop_per_step=flops / 1e9,
            train_gflops_achieved=achieved,
            matmul_peak_gflops=peak,
            fraction_of_peak=achieved / peak,
        )
    if args.profile:
        result.update(profile_training(policy, args.batch_size, args.steps, args.device, args.use_amp))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
