"""The command line's settings that every run of one invocation shares, resolved once: typed fields rather
than an argparse namespace, so what a stage reads is written down here and cannot change under it."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from benchmarks.budgets import Budget
from lerobot_near.hardware import native_bf16


@dataclass(frozen=True)
class RunOptions:
    """What a run takes from the command line besides its (method, dataset, seed) and its budget."""

    budget_name: str = "smoke"  # recorded with each result
    device: str = "cpu"  # --policy.device of lerobot-train, lerobot-eval and lerobot-near-diagnose
    threads: int = 0  # OMP_NUM_THREADS of the commands (0: torch's default)
    use_amp: bool = False  # bf16 autocast
    tag: str = ""  # names a recipe variant: its runs get rows of their own
    train_args: tuple[str, ...] = ()  # extra lerobot-train flags of a variant
    eval_batch_size: int = 1  # envs lerobot-eval steps together

    @classmethod
    def from_args(cls, args: argparse.Namespace, budget: Budget) -> RunOptions:
        """From run_benchmark's parsed flags: ``--threads=0`` takes the budget's, ``--use_amp=auto`` turns
        bf16 on on CUDA and on a CPU with native bf16 (avx512_bf16/amx_bf16)."""
        if args.use_amp == "auto":
            use_amp = args.device.startswith("cuda") or (args.device == "cpu" and native_bf16())
        else:
            use_amp = args.use_amp == "true"
        return cls(
            budget_name=args.budget,
            device=args.device,
            threads=args.threads or budget.threads,
            use_amp=use_amp,
            tag=args.tag,
            train_args=tuple(args.train_args or ()),
            eval_batch_size=args.eval_batch_size,
        )
