"""Reproduce the paper's cube-single comparison, and run OGBench's suite, with one command: data,
lerobot-train, lerobot-eval, figures.

    python -m benchmarks.run_benchmark --budget=smoke                   # minutes: checks the chain
    python -m benchmarks.run_benchmark --budget=cpu                     # 25-35 min per run, 2 CPU cores
    python -m benchmarks.run_benchmark --budget=cpu-1h --datasets=play  # an hour of one core (two at once)
    python -m benchmarks.run_benchmark --budget=cpu-15m --methods=near  # a quarter hour of one core per run
    python -m benchmarks.run_benchmark --budget=paper --device=cuda     # OGBench's protocol, for a GPU
    python -m benchmarks.run_benchmark --budget=cpu-1h --methods=near --datasets=cube-double-play  # the suite

For every dataset (play, noisy: cube-single's; or a suite dataset, benchmarks/datasets.py), method (near,
gcbc, gciql) and seed it runs the stages of benchmarks/stages.py: the data (OGBench's oracles, or the official
files when OGBench's cache has them, for the paper budget), a step calibration for wall-clock budgets,
``lerobot-train --config_path=configs/<method>_<env>_<type>.json``, ``lerobot-eval --env.type=ogbench`` on
every saved checkpoint, ``lerobot-near-diagnose`` rollouts and held-out errors for NEaR, then one result file
per run. A stage whose output file exists is done, so re-running resumes; ``--rerun=evaluate`` (any stage)
redoes one; ``--datasets``/``--methods``/``--seeds`` select runs, so independent ones can go in parallel
processes. Each run's result file is published to ``benchmarks/reports/<budget>/runs/`` (committed), and the
report (``results.md``, ``results.json``, figures) is rebuilt there from every result file found;
``--stages=report`` does only that.
"""

from __future__ import annotations

import argparse
import shutil
from dataclasses import replace
from pathlib import Path

from benchmarks.budgets import BUDGETS, Budget  # noqa: F401  (Budget: the tests' and callers' name for it)
from benchmarks.common import ROOT, subprocess_env
from benchmarks.datasets import CUBE_SINGLE, DATASETS
from benchmarks.options import RunOptions
from benchmarks.report import METHODS, publish_result, run_name, write_report
from benchmarks.stages import STAGES, Run, prepare_dataset


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget", choices=sorted(BUDGETS), default="smoke")
    p.add_argument(
        "--datasets",
        default=",".join(CUBE_SINGLE),
        help=f"comma-separated, from: {', '.join(DATASETS)} (play/noisy: cube-single's)",
    )
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--seeds", default=None, help="comma-separated; default: the budget's")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--threads", type=int, default=0, help="OMP_NUM_THREADS for the subprocesses (0: the budget's)"
    )
    p.add_argument(
        "--out", default=None, help="runs (checkpoints, logs); default benchmarks/results/<budget>"
    )
    p.add_argument(
        "--report_dir", default=None, help="result files and report; default benchmarks/reports/<budget>"
    )
    p.add_argument("--data_dir", default=None, help="default benchmarks/results/data (shared across budgets)")
    p.add_argument(
        "--stages", default="runs,report", help="'runs' (every stage of each run), 'report', or both"
    )
    p.add_argument(
        "--rerun",
        default="",
        help=f"comma-separated stages to redo for the selected runs: {', '.join(STAGES[1:])}",
    )
    p.add_argument("--tag", default="", help="names a recipe variant: its runs get rows of their own")
    p.add_argument(
        "--train_args",
        action="append",
        default=None,
        help="an extra lerobot-train flag of a variant, "
        "e.g. --train_args=--policy.num_train_refine_steps=1; repeat it for several (give it a --tag)",
    )
    p.add_argument(
        "--refine_warmup_fraction",
        type=float,
        default=None,
        help="NEaR trains its first fraction of steps with T = 1, the rest with T = 2 "
        "(--policy.train_refine_warmup_steps from the calibrated step count; default: the budget's; "
        "another value needs a --tag)",
    )
    p.add_argument(
        "--train_seconds", type=float, default=None, help="override the budget's training wall-clock"
    )
    p.add_argument(
        "--eval_episodes",
        type=int,
        default=None,
        help="override the budget's episodes per task on the final checkpoint "
        "(a quick look: give it a --tag)",
    )
    p.add_argument(
        "--curve_episodes",
        type=int,
        default=None,
        help="override the budget's episodes per task on the other checkpoints "
        "(0: evaluate only the final one)",
    )
    p.add_argument(
        "--eval_batch_size",
        type=int,
        default=1,
        help="envs lerobot-eval steps together, their plans batched (a faster evaluation, the same protocol)",
    )
    p.add_argument(
        "--use_amp",
        default="auto",
        choices=("auto", "true", "false"),
        help="bf16 autocast; auto: on where the CPU has native bf16 (avx512_bf16/amx_bf16), or on CUDA",
    )
    args = p.parse_args(argv)
    budget = BUDGETS[args.budget]
    if args.train_seconds:
        budget = replace(budget, train_seconds=args.train_seconds)
    if args.eval_episodes is not None:
        if args.eval_episodes < 1:
            p.error("--eval_episodes must be >= 1: the final checkpoint is what a row reports")
        budget = replace(budget, eval_episodes=args.eval_episodes)
    if args.curve_episodes is not None:
        if args.curve_episodes < 0:
            p.error("--curve_episodes must be >= 0 (0: evaluate only the final checkpoint)")
        budget = replace(budget, curve_episodes=args.curve_episodes)
    warmup_override = args.refine_warmup_fraction not in (None, budget.refine_warmup_fraction)
    if warmup_override:
        if not 0.0 <= args.refine_warmup_fraction < 1.0:
            p.error(
                "--refine_warmup_fraction must be in [0, 1) (0: T = 2 throughout), "
                f"got {args.refine_warmup_fraction}"
            )
        budget = replace(budget, refine_warmup_fraction=args.refine_warmup_fraction)
    overrides = (
        args.train_args
        or args.train_seconds
        or warmup_override
        or args.eval_episodes is not None
        or args.curve_episodes is not None
    )
    if overrides and not args.tag:
        p.error(
            "a variant (--train_args / --refine_warmup_fraction / --train_seconds / --eval_episodes / "
            "--curve_episodes) needs a --tag, "
            "so its rows stay apart"
        )
    if bad := [d for d in args.datasets.split(",") if d not in DATASETS]:
        p.error(f"--datasets: unknown dataset(s) {bad}; the datasets are {', '.join(DATASETS)}")
    if args.eval_batch_size < 1:
        p.error("--eval_batch_size must be >= 1")
    rerun = [s for s in args.rerun.split(",") if s]
    if bad := [s for s in rerun if s not in STAGES[1:]]:
        p.error(f"--rerun: unknown stage(s) {bad}; the stages are {', '.join(STAGES[1:])}")
    out = Path(args.out or ROOT / "benchmarks" / "results" / args.budget)
    data_dir = Path(args.data_dir or ROOT / "benchmarks" / "results" / "data")
    report_dir = Path(args.report_dir or ROOT / "benchmarks" / "reports" / args.budget)
    options = RunOptions.from_args(args, budget)
    env = subprocess_env(options.threads)
    if "runs" in args.stages.split(","):
        seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else budget.seeds
        for dataset in args.datasets.split(","):
            data = prepare_dataset(dataset, budget, data_dir, env)
            for method in args.methods.split(","):
                for seed in seeds:
                    r = Run(
                        method,
                        dataset,
                        seed,
                        budget,
                        data,
                        out / "runs" / run_name(method, dataset, seed, options.tag),
                        options,
                        env,
                    )
                    for stage in rerun:
                        for path in r.outputs(stage):
                            if path.is_dir():
                                shutil.rmtree(path)
                            elif path.exists():
                                path.unlink()
                    result = r.result()
                    publish_result(result, report_dir)
                    overall = result["final"]["overall"] if result["final"] else "–"
                    print(f"== {method} {dataset} seed {seed}: {overall} % success", flush=True)
    if "report" in args.stages.split(","):
        write_report(report_dir, args.budget, budget)


if __name__ == "__main__":
    main()
