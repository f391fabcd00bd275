"""OGBench's own JAX GCBC / GCIQL (``impls/main.py``, unchanged) on this project's data, for the reference
rows of a wall-clock budget's table: same npz files, same training time, OGBench's evaluation (50 episodes x
5 tasks).

Runs in a JAX environment with ogbench installed, from an OGBench checkout; OGBench's code stays outside the
repository, and only the result file comes in:

    python -m venv /tmp/jax && /tmp/jax/bin/pip install "jax[cpu]" flax optax distrax ml_collections \
        ogbench "wandb<0.19"
    taskset -c 0 /tmp/jax/bin/python benchmarks/parity/ogbench_reference_run.py --ogbench_path=<checkout> \
        --agent=gciql --dataset=play --train_npz=<...>/cube-single-play-1000ep.npz \
        --val_npz=<...>/cube-single-play-1000ep-val.npz --train_seconds=3600 --out=/tmp/ogbench_runs

``taskset -c 0`` plus single-threaded XLA keeps it on one core, like the budget's PyTorch runs. A probe of
``--probe_steps`` updates times OGBench's step; the run then trains ``train_seconds / s_per_step`` steps and
evaluates once at the end (main.py also evaluates at step 1; that time is not counted as training). Weights &
Biases runs offline (wandb < 0.19: OGBench's ``setup_wandb`` passes ``start_method``, which later wandb
rejects). The result file (``<out>/<method>-ogbench-jax_<dataset>_seed<seed>.json``) has the fields
``benchmarks/report.py`` reads; copy it to ``benchmarks/reports/<budget>/runs/`` and rebuild the report.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import runpy
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DATASETS = {"play": "cube-single-play-v0", "noisy": "cube-single-noisy-v0"}
# hardware.py and atomic.py need only the standard library, so they run here without lerobot_near's (torch)
# dependencies.
machine_info = runpy.run_path(str(ROOT / "lerobot_near" / "hardware.py"))["machine_info"]
write_text_atomic = runpy.run_path(str(ROOT / "lerobot_near" / "datasets" / "atomic.py"))["write_text_atomic"]


def agent_flags(agent: str, dataset: str) -> list[str]:
    """OGBench's impls/hyperparameters.sh for cube-single: GCIQL's alpha per dataset (the value our
    configs/gciql_cube_single_<dataset>.json carry, tested against OGBench), no GCBC override."""
    if agent != "gciql":
        return []
    config = json.loads((ROOT / "configs" / f"gciql_cube_single_{dataset}.json").read_text())
    return [f"--agent.alpha={config['policy']['alpha']}"]


# Run inside the child: point OGBench's dataset loader at our files and keep W&B offline, then run main.py.
BOOTSTRAP = """
import functools, runpy, sys
import ogbench, wandb
ogbench.make_env_and_datasets = functools.partial(ogbench.make_env_and_datasets, dataset_dir=sys.argv[1])
_init = wandb.init
wandb.init = lambda *a, **k: _init(*a, **{**k, "mode": "offline"})
sys.argv = ["main.py"] + sys.argv[2:]
runpy.run_path("main.py", run_name="__main__")
"""


def read_csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def run_main(args, data_dir: Path, save_dir: Path, steps: int, log_interval: int, eval_episodes: int) -> Path:
    """One main.py run; returns the folder it wrote train.csv / eval.csv to."""
    env = dict(
        os.environ,
        XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
        JAX_PLATFORMS="cpu",
        MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
        WANDB_MODE="offline",
    )
    cmd = [
        sys.executable,
        "-c",
        BOOTSTRAP,
        str(data_dir),
        f"--env_name={DATASETS[args.dataset]}",
        f"--agent=agents/{args.agent}.py",
        f"--seed={args.seed}",
        f"--train_steps={steps}",
        f"--log_interval={log_interval}",
        f"--eval_interval={steps}",
        f"--save_interval={10 * steps}",
        f"--eval_episodes={eval_episodes}",
        "--video_episodes=0",
        f"--save_dir={save_dir}",
        *agent_flags(args.agent, args.dataset),
    ]
    log = save_dir.with_suffix(".log")
    with log.open("w") as f:
        proc = subprocess.run(
            cmd, cwd=Path(args.ogbench_path) / "impls", env=env, stdout=f, stderr=subprocess.STDOUT
        )
    if proc.returncode != 0:
        raise SystemExit(f"OGBench's main.py failed ({proc.returncode}); see {log}")
    (run_dir,) = {p.parent for p in save_dir.glob("**/train.csv")}
    return run_dir


def seconds_per_step(train_rows: list[dict]) -> float:
    """Median of main.py's per-interval step time, but the first interval's (it holds the step-1 eval)."""
    times = [float(r["time/epoch_time"]) for r in train_rows]
    return float(np.median(times[1:] or times))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ogbench_path", required=True, help="an OGBench checkout (its impls/ folder is run)")
    p.add_argument("--agent", choices=("gcbc", "gciql"), required=True)
    p.add_argument("--dataset", choices=sorted(DATASETS), required=True)
    p.add_argument("--train_npz", required=True)
    p.add_argument("--val_npz", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train_seconds", type=float, default=3600.0)
    p.add_argument("--probe_steps", type=int, default=300)
    p.add_argument("--eval_episodes", type=int, default=50, help="per task, at the end")
    p.add_argument("--ogbench_revision", default="", help="the checkout's commit, recorded in the result")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    impls = Path(args.ogbench_path) / "impls" / "main.py"
    for path, what in (
        (impls, "--ogbench_path has no impls/main.py"),
        (Path(args.train_npz), "--train_npz"),
        (Path(args.val_npz), "--val_npz"),
    ):
        if not path.is_file():
            raise SystemExit(f"{what}: {path} is not a file")
    out = Path(args.out)
    name = f"{args.agent}-ogbench-jax_{args.dataset}_seed{args.seed}"
    work = out / name
    if work.exists():
        raise SystemExit(f"{work} exists: remove it or pick another --out")
    work.mkdir(parents=True)
    # OGBench reads <dir>/<dataset>.npz and <dir>/<dataset>-val.npz: links to our files, nothing copied.
    data_dir = Path(tempfile.mkdtemp(prefix="ogbench-data-"))
    (data_dir / f"{DATASETS[args.dataset]}.npz").symlink_to(Path(args.train_npz).resolve())
    (data_dir / f"{DATASETS[args.dataset]}-val.npz").symlink_to(Path(args.val_npz).resolve())
    try:
        probe = run_main(args, data_dir, work / "probe", args.probe_steps, max(args.probe_steps // 3, 1), 1)
        s_per_step = seconds_per_step(read_csv(probe / "train.csv"))
        steps = max(int(args.train_seconds / s_per_step), 1)
        log_interval = max(steps // 20, 1)
        run = run_main(args, data_dir, work / "run", steps, log_interval, args.eval_episodes)
    finally:
        shutil.rmtree(data_dir)
    train_rows, eval_rows = read_csv(run / "train.csv"), read_csv(run / "eval.csv")
    final_row = eval_rows[-1]
    per_task = {}
    for key, value in final_row.items():  # evaluation/<task_name>_success, task names ending in task1..task5
        if key.startswith("evaluation/") and key.endswith("_success") and "overall" not in key:
            per_task[str(len(per_task) + 1)] = 100 * float(value)
    step_s = seconds_per_step(train_rows)
    batch = json.loads((run / "flags.json").read_text())["agent"]["batch_size"]
    final = {
        "step": steps,
        "episodes_per_task": args.eval_episodes,
        "per_task": per_task,
        "overall": 100 * float(final_row["evaluation/overall_success"]),
    }
    result = {
        "method": args.agent,
        "dataset": args.dataset,
        "seed": args.seed,
        "goal_dims": None,
        "steps": steps,
        "batch_size": batch,
        "final": final,
        "curve": [final],
        "train_log": [],
        # main.py does not time its sampling
        "speed": {"s_per_step": step_s, "samples_per_s": batch / step_s},
        "train_wall_s": step_s * steps,
        "calibration": {
            "probe_steps": args.probe_steps,
            "s_per_step": s_per_step,
            "steps": steps,
            "train_seconds": args.train_seconds,
        },
        "implementation": "OGBench impls/main.py (JAX)",
        "tag": "-ogbench-jax",
        "threads": 1,
        "revision": args.ogbench_revision or "unknown",
        "machine": machine_info(),
    }
    path = out / f"{name}.json"
    write_text_atomic(path, json.dumps(result))
    print(
        f"{name}: {steps} steps x {batch} in {step_s * steps / 60:.0f} min, "
        f"success {final['overall']:.1f} %: {path}"
    )


if __name__ == "__main__":
    main()
