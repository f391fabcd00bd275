"""What every benchmark script shares: how commands run (environment, logs, errors), LeRobot's training log,
checkpoints on disk and one lerobot-eval call."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PROFILED_EVAL = [sys.executable, "-m", "benchmarks.profiled_eval"]


# glibc malloc returns every freed block over its mmap threshold to the kernel, so each of a training step's
# many fresh megabyte-sized tensors costs page faults; raised thresholds keep that memory for reuse
# (benchmarks/reports/cpu-15m/speed.md). Other C libraries ignore these variables.
MALLOC_REUSE = {"MALLOC_MMAP_THRESHOLD_": str(64 << 20), "MALLOC_TRIM_THRESHOLD_": str(256 << 20)}


def subprocess_env(threads: int = 0) -> dict:
    """The environment of every command the benchmark runs: headless GL, offline hub, no wandb, malloc that
    reuses freed memory (the user's settings win); with ``threads``, that many for torch and its compiler."""
    env = {**MALLOC_REUSE, **os.environ}
    env.update(MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), HF_HUB_OFFLINE="1", WANDB_MODE="disabled")
    if threads:
        # torch.compile's inductor compiles in a pool of one worker per core by default: a run on one core
        # would compile on the neighbour's too, and slow it (or its calibration probe) while it does
        env.update(OMP_NUM_THREADS=str(threads), TORCHINDUCTOR_COMPILE_THREADS=str(threads))
    return env


def run(cmd: list[str], log: Path, env: dict | None = None, watch=None, poll_s: float = 2.0):
    """Run a command, teeing its output to ``log``; fail loudly with the log's tail. With ``watch``, it is
    called every ``poll_s`` while the command runs: when it returns something other than None, the command is
    stopped and that value returned (None when the command ended by itself)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    print(f"$ {' '.join(cmd)}", flush=True)
    with open(log, "w") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
        try:
            while watch is not None and proc.poll() is None:
                verdict = watch()
                if verdict is not None:
                    proc.terminate()
                    try:
                        proc.wait(timeout=60)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                    proc.wait()
                    return verdict
                time.sleep(poll_s)
            proc.wait()
        finally:
            if proc.poll() is None:  # this process is being stopped: do not leave the command behind
                proc.kill()
                proc.wait()
    if proc.returncode:
        text = log.read_text()
        # chained tracebacks (draccus wraps config errors) put the root cause far above the tail
        causes = [line for line in text.splitlines() if re.match(r"^[\w.]*(Error|Exception): ", line)]
        raise RuntimeError(
            f"command failed ({proc.returncode}), log {log}:\n{text[-3000:]}\nerrors raised: "
            + " | ".join(causes)
        )
    return None


LOG_LINE = re.compile(
    r"INFO (\d{4}-\d\d-\d\d \d\d:\d\d:\d\d) .*? step:(\S+) .*?loss:(\S+) .*?updt_s:(\S+) data_s:(\S+)(.*)"
)


def parse_train_log(log: Path, log_freq: int | None = None, start_step: int = 0) -> list[dict]:
    """LeRobot's periodic training log lines: time, step, loss, update and data-loading seconds, extras.

    LeRobot rounds the printed step (``step:1K`` from 1000 to 1999); with ``log_freq`` the i-th line is
    taken as the i-th multiple of log_freq after ``start_step`` (a resumed run's checkpoint step) instead.
    """
    first = start_step // log_freq if log_freq else 0
    points = []
    for line in log.read_text().splitlines():
        m = LOG_LINE.search(line)
        if not m:
            continue
        stamp, step, loss, updt, data, rest = m.groups()
        point = {
            "time": datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S").timestamp(),
            "step": (first + len(points) + 1) * log_freq if log_freq else _number(step),
            "loss": float(loss),
            "updt_s": float(updt),
            "data_s": float(data),
        }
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


def evaluate(
    ckpt: Path,
    out: Path,
    episodes: int,
    device: str,
    env: dict,
    extra_args: tuple[str, ...] = (),
    task: str = "cube-single-v0",
    batch_size: int = 1,
    profiled: bool = False,
) -> dict:
    """lerobot-eval on the five tasks of OGBench env ``task`` (cached in ``out``); ``extra_args`` e.g. policy
    overrides; ``batch_size`` envs stepped together in this process (one batched planning call for all of
    them). LeRobot's default, one process per env, costs ~0.8 GB each and no speed on a core per run: two
    evaluations of 10 envs side by side ran this project's 24 GiB machine out of memory. ``profiled``:
    through `benchmarks.profiled_eval`, the same evaluation that also returns the median steps to success,
    episodes per minute and where the time went."""
    info_path = out / "eval_info.json"
    if not info_path.exists():
        if out.exists():
            shutil.rmtree(out)
        cmd = [
            *(PROFILED_EVAL if profiled else [str(BIN / "lerobot-eval")]),
            f"--policy.path={ckpt}",
            f"--policy.device={device}",
            "--env.type=ogbench",
            f"--env.task={task}",
            "--env.render_goal=false",
            "--env.video=false",
            f"--eval.n_episodes={episodes}",
            f"--eval.batch_size={batch_size}",
            "--eval.use_async_envs=false",
            f"--output_dir={out}",
            *extra_args,
        ]
        run(cmd, out.parent / f"{out.name}.log", env)
    info = json.loads(info_path.read_text())
    # string keys, as they come back from result.json
    per_task = {str(t["task_id"]): 100 * float(np.mean(t["metrics"]["successes"])) for t in info["per_task"]}
    result = {
        "per_task": per_task,
        "overall": float(info["overall"]["pc_success"]),
        "eval_s": info["overall"].get("eval_s"),
    }
    if profiled:
        profile = json.loads((out / "episodes.json").read_text())
        # success is already above (lerobot-eval's own); the episodes stay in the file
        skip = ("episodes", "success", "success_per_task")
        result.update({k: v for k, v in profile.items() if k not in skip})
    return result


def git_revision() -> str:
    proc = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=ROOT)
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, cwd=ROOT
    )
    return (
        proc.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
        if proc.returncode == 0
        else "unknown"
    )
