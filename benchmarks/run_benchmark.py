"""Reproduce the paper's cube-single comparison with one command: data, lerobot-train, lerobot-eval, figures.

    python benchmarks/run_benchmark.py --budget=smoke                  # minutes: checks the chain
    python benchmarks/run_benchmark.py --budget=cpu                    # 25-35 min of training per run, 2 CPU cores
    python benchmarks/run_benchmark.py --budget=cpu-1h --datasets=play # one hour of one core per run (run two at once)
    python benchmarks/run_benchmark.py --budget=paper --device=cuda    # OGBench's protocol, for a GPU

For every dataset (play, noisy), method (near, gcbc, gciql) and seed it collects the data with OGBench's
oracles (or converts the official files when ~/.ogbench/data has them, for the paper budget), trains with
``lerobot-train --config_path=configs/<method>_cube_single_<dataset>.json``, evaluates every saved checkpoint
with ``lerobot-eval --env.type=ogbench`` on the five OGBench tasks, and runs ``lerobot-near-diagnose`` on the
final NEaR checkpoints. Finished steps are cached (re-running resumes; ``--datasets``/``--methods`` select
subsets, so independent runs can go in parallel processes), and every invocation rewrites the report from all
results found: ``results.json``, ``results.md`` and the figures, under ``benchmarks/results/<budget>/``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime
from pathlib import Path

import numpy as np

from lerobot_near.datasets.atomic import write_text_atomic
from lerobot_near.hardware import machine_info, native_bf16

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
DATASETS = ("play", "noisy")
METHODS = ("near", "gcbc", "gciql")
# Published success (%) on cube-single, OGBench protocol (8 seeds); see ../shared/reference/ogbench.md.
REFERENCES = {
    "GCBC (OGBench)": {"play": "6 ± 2", "noisy": "8 ± 3"},
    "GCIVL (OGBench)": {"play": "53 ± 4", "noisy": "71 ± 9"},
    "GCIQL (OGBench)": {"play": "68 ± 6", "noisy": "99 ± 1"},
    "NEaR (paper)": {"play": "93 ± 2", "noisy": "98 ± 1"},
}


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


BUDGETS = {
    "smoke": Budget(
        train_episodes=6, val_episodes=1, seeds=[0], eval_episodes=1, curve_episodes=1,
        steps={"near": 20, "gcbc": 20, "gciql": 20}, batch_size={"near": 16, "gcbc": 32, "gciql": 32},
        checkpoints=2, diagnose_episodes=1, episode_length=301,
        extra_train_args=["--policy.dim_model=32", "--policy.n_layers=1", "--policy.n_heads=2"],
    ),
    "cpu": Budget(
        train_episodes=200, val_episodes=20, seeds=[0, 1, 2], eval_episodes=10, curve_episodes=4,
        # the baselines see as many training samples as NEaR (256k), not as many minutes: see README
        steps={"near": 4000, "gcbc": 1000, "gciql": 1000}, batch_size={"near": 64, "gcbc": 256, "gciql": 256},
        checkpoints=4, diagnose_episodes=4,
    ),
    # One hour of training on one core per run, on the full-size datasets, OGBench's evaluation protocol.
    # ``steps`` only bounds the calibration; the run's step count comes from the measured s/step.
    "cpu-1h": Budget(
        train_episodes=1000, val_episodes=100, seeds=[0, 1, 2], eval_episodes=50, curve_episodes=10,
        steps={"near": 100_000, "gcbc": 1_000_000, "gciql": 1_000_000},
        batch_size={"near": 64, "gcbc": 256, "gciql": 256}, checkpoints=4, diagnose_episodes=0,
        train_seconds=3600.0, threads=1,
    ),
    "paper": Budget(
        train_episodes=1000, val_episodes=100, seeds=list(range(8)), eval_episodes=50, curve_episodes=10,
        steps={"near": 100_000, "gcbc": 1_000_000, "gciql": 1_000_000},
        batch_size={"near": 256, "gcbc": 1024, "gciql": 1024}, checkpoints=10, diagnose_episodes=10,
    ),
}
# The smoke budget's tiny NEaR model flags do not apply to the baselines.
BASELINE_SKIPS_EXTRA = {"gcbc", "gciql"}


def subprocess_env(threads: int = 0) -> dict:
    """The environment of every command the benchmark runs: headless GL, offline hub, no wandb."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}
    if threads:
        env["OMP_NUM_THREADS"] = str(threads)
    return env


def run(cmd: list[str], log: Path, env: dict | None = None) -> None:
    """Run a command, teeing its output to ``log``; fail loudly with the log's tail."""
    log.parent.mkdir(parents=True, exist_ok=True)
    print(f"$ {' '.join(cmd)}", flush=True)
    with open(log, "w") as f:
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    if proc.returncode:
        text = log.read_text()
        # chained tracebacks (draccus wraps config errors) put the root cause far above the tail
        causes = [line for line in text.splitlines() if re.match(r"^[\w.]*(Error|Exception): ", line)]
        raise RuntimeError(
            f"command failed ({proc.returncode}), log {log}:\n{text[-3000:]}\nerrors raised: " + " | ".join(causes)
        )


def prepare_dataset(name: str, budget: Budget, data_dir: Path, env: dict) -> tuple[str, Path]:
    """A cached LeRobotDataset for `name`: the official files if cached by OGBench (paper budget), else
    collected with OGBench's oracles at the budget's size."""
    official = Path("~/.ogbench/data").expanduser() / f"cube-single-{name}-v0.npz"
    tag = "official" if official.exists() and budget.train_episodes >= 1000 else f"{budget.train_episodes}ep"
    repo_id = f"local/cube-single-{name}-{tag}"
    root = data_dir / "lerobot" / f"cube-single-{name}-{tag}"
    if (root / "meta" / "info.json").exists():
        return repo_id, root
    log = data_dir / "logs" / f"{name}-{tag}.log"
    if tag == "official":
        cmd = [str(BIN / "lerobot-near-convert"), f"--npz_path={official}", f"--repo_id={repo_id}", f"--root={root}"]
    else:
        cmd = [
            str(BIN / "lerobot-near-collect"), f"--dataset_type={name}", f"--num_episodes={budget.train_episodes}",
            f"--num_val_episodes={budget.val_episodes}", f"--episode_length={budget.episode_length}",
            f"--save_path={data_dir / 'npz' / f'cube-single-{name}-{tag}.npz'}", "--overwrite=true",
            "--convert=true", f"--repo_id={repo_id}", f"--root={root}",
        ]  # fmt: skip
    run(cmd, log, env)
    return repo_id, root


LOG_LINE = re.compile(r"INFO (\d{4}-\d\d-\d\d \d\d:\d\d:\d\d) .*? step:(\S+) .*?loss:(\S+) .*?updt_s:(\S+) data_s:(\S+)(.*)")


def parse_train_log(log: Path, log_freq: int | None = None) -> list[dict]:
    """LeRobot's periodic training log lines: time, step, loss, update and data-loading seconds, extras.

    LeRobot rounds the printed step (``step:1K`` from 1000 to 1999); with ``log_freq`` the i-th line is
    taken as step i * log_freq instead.
    """
    points = []
    for line in log.read_text().splitlines():
        m = LOG_LINE.search(line)
        if not m:
            continue
        stamp, step, loss, updt, data, rest = m.groups()
        point = {
            "time": datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S").timestamp(),
            "step": (len(points) + 1) * log_freq if log_freq else _number(step),
            "loss": float(loss), "updt_s": float(updt), "data_s": float(data),
        }  # fmt: skip
        for key, value in re.findall(r"(\w+):(-?[\d.e+-]+)", rest):
            if key in ("near_loss", "action_loss", "energy_drop", "step_size", "critic_loss", "actor_loss"):
                point[key] = float(value)
        points.append(point)
    return points


def _number(text: str) -> int:
    """LeRobot prints big numbers as 1K, 2M."""
    scale = {"K": 1e3, "M": 1e6, "B": 1e9}.get(text[-1], 1)
    return int(float(text.rstrip("KMB")) * scale)


def checkpoints(train_dir: Path) -> dict[int, Path]:
    """Saved checkpoints by training step (LeRobot names them 000500/, 001000/, ...)."""
    ckpts = train_dir / "checkpoints"
    found = (p for p in ckpts.iterdir() if p.name.isdigit()) if ckpts.exists() else ()
    return dict(sorted((int(p.name), p / "pretrained_model") for p in found))


def evaluate(ckpt: Path, out: Path, episodes: int, device: str, env: dict, extra_args: tuple[str, ...] = ()) -> dict:
    """lerobot-eval on the five cube-single tasks (cached in ``out``); ``extra_args`` e.g. policy overrides."""
    info_path = out / "eval_info.json"
    if not info_path.exists():
        if out.exists():
            shutil.rmtree(out)
        cmd = [
            str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", f"--policy.device={device}", "--env.type=ogbench",
            "--env.task=cube-single-v0", "--env.render_goal=false", "--env.video=false",
            f"--eval.n_episodes={episodes}", "--eval.batch_size=1", f"--output_dir={out}", *extra_args,
        ]  # fmt: skip
        run(cmd, out.parent / f"{out.name}.log", env)
    info = json.loads(info_path.read_text())
    # string keys, as they come back from result.json
    per_task = {str(t["task_id"]): 100 * float(np.mean(t["metrics"]["successes"])) for t in info["per_task"]}
    return {"per_task": per_task, "overall": float(info["overall"]["pc_success"]), "eval_s": info["overall"].get("eval_s")}


def run_name(method: str, dataset: str, seed: int, tag: str = "") -> str:
    return f"{method}{tag}_{dataset}_seed{seed}"


def git_revision() -> str:
    proc = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=ROOT)
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, cwd=ROOT)
    return proc.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "") if proc.returncode == 0 else "unknown"


def train_command(method: str, dataset: str, seed: int, budget: Budget, data: tuple[str, Path], args, steps: int,
                  train_dir: Path, log_freq: int, save_freq: int) -> list[str]:  # fmt: skip
    repo_id, root = data
    cmd = [
        str(BIN / "lerobot-train"), f"--config_path={ROOT / 'configs' / f'{method}_cube_single_{dataset}.json'}",
        f"--dataset.repo_id={repo_id}", f"--dataset.root={root}", f"--policy.device={args.device}",
        f"--steps={steps}", f"--batch_size={budget.batch_size[method]}", f"--save_freq={save_freq}",
        f"--log_freq={log_freq}", f"--seed={1000 + seed}", f"--output_dir={train_dir}",
        f"--policy.use_amp={str(args.use_amp).lower()}",
    ]  # fmt: skip
    if method not in BASELINE_SKIPS_EXTRA:
        cmd += budget.extra_train_args
    return cmd + list(args.train_args)


def calibrate_steps(method: str, dataset: str, seed: int, budget: Budget, data, run_dir: Path, args, env) -> dict:
    """The step count that fills ``budget.train_seconds``: a short lerobot-train with the run's own settings
    (same data, batch, dtype, threads, machine load), timed by LeRobot's own per-step log (update + data)."""
    path = run_dir / "calibration.json"
    if path.exists():
        return json.loads(path.read_text())
    probe_steps, log_freq = 60, 20
    probe_dir = run_dir / "calibration"
    if probe_dir.exists():
        shutil.rmtree(probe_dir)
    cmd = train_command(method, dataset, seed, budget, data, args, probe_steps, probe_dir, log_freq, probe_steps)
    run(cmd, run_dir / "calibration.log", env)
    points = parse_train_log(run_dir / "calibration.log", log_freq)
    if not points:
        raise RuntimeError(f"calibration of {run_dir.name} logged no step times: see {run_dir / 'calibration.log'}")
    # the first log window holds the warm-up steps
    s_per_step = float(np.median([p["updt_s"] + p["data_s"] for p in points[1:] or points]))
    steps = int(min(budget.train_seconds / s_per_step, budget.steps[method]))
    calibration = {"probe_steps": probe_steps, "s_per_step": s_per_step, "steps": steps, "train_seconds": budget.train_seconds}
    shutil.rmtree(probe_dir)
    write_text_atomic(path, json.dumps(calibration))
    return calibration


def run_one(method: str, dataset: str, seed: int, budget: Budget, data: tuple[str, Path], out: Path, args, env) -> dict:
    """Train, evaluate every checkpoint and (for NEaR) diagnose one (method, dataset, seed)."""
    run_dir = out / "runs" / run_name(method, dataset, seed, args.tag)
    result_path = run_dir / "result.json"
    if result_path.exists():
        result = json.loads(result_path.read_text())
        if "held_out" not in result:  # a run finished before the held-out stage existed
            result["held_out"] = measure_held_out(method, run_dir, data[1], args, env)
            write_text_atomic(result_path, json.dumps(result))
        return result
    repo_id, root = data
    calibration = None
    if budget.train_seconds:
        calibration = calibrate_steps(method, dataset, seed, budget, data, run_dir, args, env)
        steps = calibration["steps"]
    else:
        steps = budget.steps[method]
    train_dir = run_dir / "train"
    log_freq = max(min(steps // 20, 200), 1)
    train_log = run_dir / "train.log"
    if steps not in checkpoints(train_dir):
        if train_dir.exists():
            shutil.rmtree(train_dir)
        save_freq = max(steps // budget.checkpoints, 1)
        cmd = train_command(method, dataset, seed, budget, data, args, steps, train_dir, log_freq, save_freq)
        start = time.time()
        run(cmd, train_log, env)
        (run_dir / "train_wall_s.txt").write_text(f"{time.time() - start:.1f}\n")
        # the largest child so far: the training process, unless an earlier run of this invocation was larger
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        (run_dir / "train_peak_rss_mb.txt").write_text(f"{peak:.0f}\n")
    log_points = parse_train_log(train_log, log_freq)
    curve = []
    for step, ckpt in checkpoints(train_dir).items():
        episodes = budget.eval_episodes if step == steps else budget.curve_episodes
        res = evaluate(ckpt, run_dir / "eval" / f"step_{step}", episodes, args.device, env)
        curve.append({"step": step, "episodes_per_task": episodes, **res})
    diagnose = None
    if method == "near" and budget.diagnose_episodes:
        diag_dir = run_dir / "diagnose"
        if not (diag_dir / "episodes.json").exists():
            cmd = [
                str(BIN / "lerobot-near-diagnose"), f"--policy_path={train_dir / 'checkpoints' / 'last' / 'pretrained_model'}",
                f"--n_episodes={budget.diagnose_episodes}", f"--output_dir={diag_dir}", f"--label={dataset}",
                f"--device={args.device}",
            ]  # fmt: skip
            run(cmd, run_dir / "diagnose.log", env)
        diagnose = str(diag_dir / "episodes.json")
    speed = {}
    if log_points:
        updt = np.array([p["updt_s"] for p in log_points[1:] or log_points])
        data_s = np.array([p["data_s"] for p in log_points[1:] or log_points])
        speed = {
            "s_per_step": float(np.median(updt + data_s)),
            "samples_per_s": budget.batch_size[method] / float(np.median(updt + data_s)),
            "data_loading_share": float(np.sum(data_s) / np.sum(updt + data_s)),
        }
    wall, rss = run_dir / "train_wall_s.txt", run_dir / "train_peak_rss_mb.txt"
    policy_cfg = json.loads((train_dir / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    result = {
        "method": method, "dataset": dataset, "seed": seed, "goal_dims": policy_cfg.get("goal_dims"), "steps": steps, "batch_size": budget.batch_size[method],
        "final": curve[-1] if curve else None, "curve": curve, "train_log": log_points, "speed": speed,
        "train_wall_s": float(wall.read_text()) if wall.exists() else None, "diagnose": diagnose,
        "train_peak_rss_mb": float(rss.read_text()) if rss.exists() else None,
        "held_out": measure_held_out(method, run_dir, root, args, env),
        "calibration": calibration, "use_amp": args.use_amp, "threads": budget.threads or args.threads or None,
        "machine": machine_info(), "revision": git_revision(), "budget": args.budget, "tag": args.tag, "train_args": list(args.train_args),
    }  # fmt: skip
    write_text_atomic(result_path, json.dumps(result))
    return result


def measure_held_out(method: str, run_dir: Path, root: Path, args, env) -> dict | None:
    """NEaR only: the planner's and the inverse model's errors on the val split (lerobot_near/policies/near/held_out.py)."""
    val_root = root.parent / f"{root.name}-val"
    if method != "near" or not (val_root / "meta" / "info.json").exists():
        return None
    out = run_dir / "held_out"
    cmd = [
        str(BIN / "lerobot-near-diagnose"), f"--policy_path={run_dir / 'train' / 'checkpoints' / 'last' / 'pretrained_model'}",
        "--n_episodes=0", f"--val_dataset_root={val_root}", f"--output_dir={out}", f"--device={args.device}",
    ]  # fmt: skip
    run(cmd, run_dir / "held_out.log", env)
    return json.loads((out / "held_out.json").read_text())


def _mean_std(values: list[float]) -> str:
    if not values:
        return "–"
    if len(values) == 1:
        return f"{values[0]:.0f}"
    return f"{np.mean(values):.0f} ± {np.std(values):.0f}"


def _row_label(method: str, goal_dims: tuple[int, ...] | None) -> str:
    """NEaR rows name their goal dims, the variant that matters most on OGBench goals."""
    if not method.startswith("near"):
        return f"{method} (this repo)"
    return f"{method} (this repo goal: all dims)" if goal_dims is None else f"{method} (this repo goal dims {list(goal_dims)})"


def publish_result(result: dict, report_dir: Path) -> Path:
    """A finished run's small result file, committed under benchmarks/reports/<budget>/runs/: the report is
    rebuilt from all of them, so runs made in different sessions (and checkouts) add up into one table."""
    path = report_dir / "runs" / f"{run_name(result['method'], result['dataset'], result['seed'], result.get('tag', ''))}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(result, indent=1))
    return path


def training_minutes(result: dict) -> float | None:
    """Training wall-clock from LeRobot's log timestamps, extrapolated over the steps before the first line."""
    log = result.get("train_log") or []
    if len(log) < 2 or log[-1]["step"] == log[0]["step"]:
        return None
    per_step = (log[-1]["time"] - log[0]["time"]) / (log[-1]["step"] - log[0]["step"])
    return per_step * result["steps"] / 60


def write_report(report_dir: Path, budget_name: str, budget: Budget) -> None:
    results = [json.loads(p.read_text()) for p in sorted(report_dir.glob("runs/*.json"))]
    by = {}
    for r in results:
        if r["final"]:
            dims = tuple(r["goal_dims"]) if r.get("goal_dims") else None
            by.setdefault((r["method"] + r.get("tag", ""), r["dataset"], dims), []).append(r)
    lines = [
        f"# cube-single benchmark, budget `{budget_name}`",
        "",
        f"Data: {budget.train_episodes} train episodes per dataset collected with OGBench's oracles (official: 1000). "
        f"Evaluation: {budget.eval_episodes} episodes per task × 5 tasks (OGBench: 50), "
        f"seeds: the `seeds` column (budget default {len(budget.seeds)}; OGBench: 8). Success in %, mean ± std over seeds.",
        "",
        "| method | dataset | steps × batch | train min | seeds | task 1 | task 2 | task 3 | task 4 | task 5 | overall | s/step | data share | revision |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    summary = {}
    def order(item):
        (method, dataset, dims), runs = item
        return DATASETS.index(dataset), METHODS.index(runs[0]["method"]), method, str(dims)

    for (method, dataset, dims), runs in sorted(by.items(), key=order):
        tasks = [_mean_std([r["final"]["per_task"][str(t)] for r in runs]) for t in range(1, 6)]
        overall = [r["final"]["overall"] for r in runs]
        sps = [r["speed"].get("s_per_step") for r in runs if r["speed"]]
        share = [r["speed"].get("data_loading_share") for r in runs if r["speed"]]
        speed = f"{np.mean(sps):.2f} | {100 * np.mean(share):.1f} %" if sps else "– | –"
        steps = sorted({r["steps"] for r in runs})
        steps_text = str(steps[0]) if len(steps) == 1 else f"{steps[0]}-{steps[-1]}"
        minutes = [m for m in map(training_minutes, runs) if m]
        revisions = ", ".join(sorted({r.get("revision", "?")[:8] for r in runs}))
        head = (f"| {_row_label(method, dims)} | {dataset} | {steps_text} × {runs[0]['batch_size']} | "
                f"{f'{np.mean(minutes):.0f}' if minutes else '–'} | {len(runs)} | ")  # fmt: skip
        lines.append(head + " | ".join(tasks) + f" | **{_mean_std(overall)}** | {speed} | {revisions} |")
        key = f"{method}/{dataset}"
        key = key if key not in summary else f"{key}/goal_dims={list(dims) if dims else 'all'}"
        summary[key] = {"overall_mean": float(np.mean(overall)), "overall_std": float(np.std(overall)), "n_seeds": len(runs)}
    held = [(key, runs) for key, runs in sorted(by.items(), key=lambda kv: (DATASETS.index(kv[0][1]), str(kv[0][2])))
            if all(r.get("held_out") for r in runs)]  # fmt: skip
    if held:
        j_max = max(int(j) for j in held[0][1][0]["held_out"]["inverse_dynamics_r2_mean"])
        lines += [
            "", "Held-out errors on the val split, R² (1 = perfect), mean over seeds: the inverse model's action for a "
            "target j env steps ahead, and the planner's first free token (one stride ahead, planned from noise).", "",
            f"| method | dataset | inverse model j = 1 | inverse model j = {j_max} | plan: effector xyz | plan: gripper | plan: cube xyz | plan: all varying dims |",
            "|---|---|---|---|---|---|---|---|",
        ]  # fmt: skip
        for (method, dataset, dims), runs in held:
            h = [r["held_out"] for r in runs]
            idm = [f"{np.mean([x['inverse_dynamics_r2_mean'][str(j)] for x in h]):.2f}" for j in (1, j_max)]
            plan = [f"{np.mean([x['plan_next_token_r2'][k] for x in h]):.2f}" for k in ("effector_xyz", "gripper", "cube_xyz", "all_varying_dims")]
            lines.append(f"| {_row_label(method, dims)} | {dataset} | " + " | ".join(idm + plan) + " |")
    lines += ["", "Published references (OGBench protocol: 1M steps × batch 1024 for the baselines, 50 episodes × 5 tasks, 8 seeds):", "",
              "| method | play | noisy |", "|---|---|---|"]  # fmt: skip
    lines += [f"| {name} | {v['play']} | {v['noisy']} |" for name, v in REFERENCES.items()]
    figures = make_figures(report_dir, results)
    if figures:
        lines += ["", "Figures: " + ", ".join(f"`{f.relative_to(report_dir)}`" for f in figures)]
    write_text_atomic(report_dir / "results.md", "\n".join(lines) + "\n")
    write_text_atomic(report_dir / "results.json", json.dumps({"budget": budget_name, "config": asdict(budget), "summary": summary}, indent=1))
    print("\n".join(lines))


def make_figures(out: Path, results: list[dict]) -> list[Path]:
    import matplotlib

    from lerobot_near.policies.near.diagnostics import plot_success_length_cdf

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = []
    diag = [json.loads(Path(r["diagnose"]).read_text()) for r in results if r.get("diagnose") and Path(r["diagnose"]).exists()]
    if diag:
        for d in diag:
            d["label"] = f"NEaR trained on {d['label']}"
        path = out / "fig3_success_length_cdf.png"
        plot_success_length_cdf(diag, path)
        figures.append(path)
    curves = [r for r in results if r["curve"]]
    if curves:
        fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
        for r in curves:
            label = f"{r['method']} {r['dataset']} s{r['seed']}"
            steps = [c["step"] for c in r["curve"]]
            axes[0].plot(steps, [c["overall"] for c in r["curve"]], "-o", label=label)
            if r["train_log"]:
                t0 = r["train_log"][0]["time"]
                log_steps = {p["step"]: p["time"] - t0 for p in r["train_log"]}
                wall = [np.interp(s, list(log_steps), list(log_steps.values())) / 60 for s in steps]
                axes[1].plot(wall, [c["overall"] for c in r["curve"]], "-o", label=label)
                key = "near_loss" if r["method"] == "near" else "loss"
                axes[2].plot([p["step"] for p in r["train_log"]], [p.get(key, p["loss"]) for p in r["train_log"]], label=f"{label} ({key})")
        axes[0].set(xlabel="training step", ylabel="success (%)", title="success vs steps")
        axes[1].set(xlabel="training wall-clock (min)", ylabel="success (%)", title="success vs time")
        axes[2].set(xlabel="training step", ylabel="training loss", title="loss (NEaR: L_NEaR)", yscale="log")
        for ax in axes:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / "learning_curve.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        figures.append(path)
    return figures


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget", choices=sorted(BUDGETS), default="smoke")
    p.add_argument("--datasets", default=",".join(DATASETS))
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--seeds", default=None, help="comma-separated; default: the budget's")
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=0, help="OMP_NUM_THREADS for the subprocesses (0: leave unset)")
    p.add_argument("--out", default=None, help="runs (checkpoints, logs); default benchmarks/results/<budget>")
    p.add_argument("--report_dir", default=None, help="result files and report; default benchmarks/reports/<budget>")
    p.add_argument("--tag", default="", help="names a recipe variant: its runs get rows of their own")
    p.add_argument("--train_args", nargs="*", default=[], help="extra lerobot-train flags of a variant, e.g. "
                   "--train_args=--policy.num_train_refine_steps=1 (give it a --tag)")
    p.add_argument("--train_seconds", type=float, default=None, help="override the budget's training wall-clock")
    p.add_argument("--use_amp", default="auto", choices=("auto", "true", "false"),
                   help="bf16 autocast; auto: on where the CPU has native bf16 (avx512_bf16/amx_bf16), or on CUDA")
    p.add_argument("--data_dir", default=None, help="default benchmarks/results/data (shared across budgets)")
    p.add_argument("--report_only", action="store_true", help="rebuild results.md/json and figures from finished runs")
    args = p.parse_args()
    budget = BUDGETS[args.budget]
    if args.train_seconds:
        budget = replace(budget, train_seconds=args.train_seconds)
    if (args.train_args or args.train_seconds) and not args.tag:
        p.error("a variant (--train_args / --train_seconds) needs a --tag, so its rows stay apart")
    out = Path(args.out or ROOT / "benchmarks" / "results" / args.budget)
    data_dir = Path(args.data_dir or ROOT / "benchmarks" / "results" / "data")
    report_dir = Path(args.report_dir or ROOT / "benchmarks" / "reports" / args.budget)
    out.mkdir(parents=True, exist_ok=True)
    args.threads = args.threads or budget.threads
    if args.use_amp == "auto":
        args.use_amp = args.device.startswith("cuda") or (args.device == "cpu" and native_bf16(machine_info()))
    else:
        args.use_amp = args.use_amp == "true"
    env = subprocess_env(args.threads)
    if not args.report_only:
        seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else budget.seeds
        for dataset in args.datasets.split(","):
            data = prepare_dataset(dataset, budget, data_dir, env)
            for method in args.methods.split(","):
                for seed in seeds:
                    r = run_one(method, dataset, seed, budget, data, out, args, env)
                    publish_result(r, report_dir)
                    print(f"== {method} {dataset} seed {seed}: {r['final']['overall'] if r['final'] else '–'} % success", flush=True)
    write_report(report_dir, args.budget, budget)


if __name__ == "__main__":
    main()
