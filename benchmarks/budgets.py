"""The benchmark's budgets: data size, training steps or wall-clock, batch, evaluation, seeds, per method.

One place that the benchmark, its report and the docs read; a budget's recipe (the quarter hour's batch and T
schedule, for one) lives here and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass
class Budget:
    train_episodes: int
    val_episodes: int
    seeds: list[int]
    eval_episodes: int  # per task, final checkpoint
    curve_episodes: int  # per task, intermediate checkpoints (learning curve)
    steps: dict[str, int]
    batch_size: dict[str, int]
    checkpoints: int  # saved (and evaluated) checkpoints per run
    diagnose_episodes: int  # per task, lerobot-near-diagnose with N=12 draws per t_g
    episode_length: int = 1001
    extra_train_args: list[str] = field(default_factory=list)
    # Wall-clock training budget per run: the step count is calibrated on this machine before training
    # (a short lerobot-train with the same settings), so a faster CPU fits more steps in the same time.
    train_seconds: float | None = None
    # torch threads per run (OMP_NUM_THREADS); 0 leaves the default. 1 lets two runs share a 2-core machine.
    threads: int = 0
    # --policy.batch_multiplier of the baselines: each step trains on batch_size x k frames, the loader
    # delivering batch_size of them (see GoalConditionedBaselineConfig.batch_multiplier).
    batch_multiplier: dict[str, int] = field(default_factory=dict)
    # NEaR trains this first fraction of its calibrated steps with T = 1, the rest with T = 2 (a short
    # budget's recipe: the T = 1 steps cost half as much); --refine_warmup_fraction overrides it.
    refine_warmup_fraction: float = 0.0

    def samples_per_step(self, method: str) -> int:
        return self.batch_size[method] * self.batch_multiplier.get(method, 1)


BUDGETS = {
    "smoke": Budget(
        train_episodes=6,
        val_episodes=1,
        seeds=[0],
        eval_episodes=1,
        curve_episodes=1,
        steps={"near": 20, "gcbc": 20, "gciql": 20},
        batch_size={"near": 16, "gcbc": 32, "gciql": 32},
        checkpoints=2,
        diagnose_episodes=1,
        episode_length=301,
        extra_train_args=["--policy.dim_model=32", "--policy.n_layers=1", "--policy.n_heads=2"],
    ),
    "cpu": Budget(
        train_episodes=200,
        val_episodes=20,
        seeds=[0, 1, 2],
        eval_episodes=10,
        curve_episodes=4,
        # the baselines see as many training samples as NEaR (256k), not as many minutes:
        # benchmarks/reports/cpu/README.md
        steps={"near": 4000, "gcbc": 1000, "gciql": 1000},
        batch_size={"near": 64, "gcbc": 256, "gciql": 256},
        checkpoints=4,
        diagnose_episodes=4,
    ),
    # One hour of training on one core per run, on the full-size datasets, OGBench's evaluation protocol.
    # ``steps`` only bounds the calibration; the run's step count comes from the measured s/step.
    "cpu-1h": Budget(
        train_episodes=1000,
        val_episodes=100,
        seeds=[0, 1, 2],
        eval_episodes=50,
        curve_episodes=10,
        steps={"near": 100_000, "gcbc": 1_000_000, "gciql": 1_000_000},
        batch_size={"near": 64, "gcbc": 256, "gciql": 256},
        checkpoints=4,
        diagnose_episodes=0,
        train_seconds=3600.0,
        threads=1,
        # the baselines train on OGBench's 1024 frames per step, 3/4 of them drawn from memory
        batch_multiplier={"gcbc": 4, "gciql": 4},
    ),
    "paper": Budget(
        train_episodes=1000,
        val_episodes=100,
        seeds=list(range(8)),
        eval_episodes=50,
        curve_episodes=10,
        steps={"near": 100_000, "gcbc": 1_000_000, "gciql": 1_000_000},
        batch_size={"near": 256, "gcbc": 1024, "gciql": 1024},
        checkpoints=10,
        diagnose_episodes=10,
    ),
}
# A quarter of an hour of one core (issue 20: learning per CPU-minute), otherwise as cpu-1h; the same gradient
# as autograd's, compiled (energy.py), so the quarter hour is spent on steps rather than overhead. NEaR's
# quarter-hour recipe is short of updates, not of samples: batch 32 and T = 1 for the first half of the steps
# (both measured in benchmarks/reports/cpu-15m/results.md).
BUDGETS["cpu-15m"] = replace(
    BUDGETS["cpu-1h"],
    train_seconds=900.0,
    seeds=[0, 1],
    checkpoints=3,
    batch_size={**BUDGETS["cpu-1h"].batch_size, "near": 32},
    refine_warmup_fraction=0.5,
    extra_train_args=["--policy.energy_grad=compiled"],
)
