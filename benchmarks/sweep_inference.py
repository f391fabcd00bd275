"""Sweep NEaR's inference knobs on trained checkpoints: no retraining, one lerobot-eval per setting.

    python -m benchmarks.sweep_inference \\
        --policy_paths=benchmarks/results/cpu/runs/near_play_seed0/train/checkpoints/last/pretrained_model \\
        --settings="K=4:--policy.n_action_steps=4" "K=8:--policy.n_action_steps=8" \\
                   "T=3:--policy.num_inference_refine_steps=3" --n_episodes=10 --out=benchmarks/results/sweep

Planning knobs (replanning period K, refinement steps T, noise draws per candidate, candidate t_g) only act at
inference, so they can be tuned on one checkpoint in minutes. Each setting is ``label:flag flag ...`` with
lerobot-eval flags; an empty flag list (``default:``) keeps the checkpoint's own config. Each evaluation runs
through `benchmarks.profiled_eval` (lerobot-eval, recording steps and time). Writes ``sweep.md`` (success per
task and overall, median env steps to success and episodes per minute, one row per checkpoint and setting)
and ``sweep.json`` under ``--out``; finished evaluations are cached there.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from benchmarks.common import evaluate, subprocess_env
from lerobot_near.core.atomic import write_text_atomic


def parse_setting(text: str) -> tuple[str, tuple[str, ...]]:
    label, sep, flags = text.partition(":")
    if not sep or not label.strip():
        raise ValueError(
            f"A setting is 'label:--flag=value ...', got {text!r} (e.g. 'K=8:--policy.n_action_steps=8')."
        )
    bad = [f for f in flags.split() if not f.startswith("--")]
    if bad:
        raise ValueError(f"Setting {label!r}: {bad} are not lerobot-eval flags (they start with --).")
    return label.strip(), tuple(flags.split())


def trained_env_task(ckpt: Path) -> str:
    """The OGBench task a checkpoint was trained for (its train_config.json), cube-single's without one."""
    train_config = ckpt / "train_config.json"
    if train_config.exists():
        task = (json.loads(train_config.read_text()).get("env") or {}).get("task")
        if task:
            return task
    return "cube-single-v0"


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy_paths", nargs="+", required=True, help="checkpoint folders (…/pretrained_model)")
    p.add_argument("--settings", nargs="+", required=True, help="label:--flag=value ...")
    p.add_argument("--n_episodes", type=int, default=10, help="per task")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default="benchmarks/results/sweep")
    p.add_argument(
        "--env_task", default=None, help="OGBench task; default: the checkpoint's train_config.json env.task"
    )
    p.add_argument("--eval_batch_size", type=int, default=1, help="envs lerobot-eval steps together")
    args = p.parse_args(argv)
    settings = [parse_setting(s) for s in args.settings]
    missing = [c for c in args.policy_paths if not (Path(c) / "config.json").exists()]
    if missing:
        raise FileNotFoundError(
            f"No checkpoint (config.json) in {missing}: pass …/checkpoints/<step>/pretrained_model folders."
        )
    out = Path(args.out)
    env = subprocess_env()
    rows = []
    for i, ckpt in enumerate(args.policy_paths):
        for label, flags in settings:
            name = f"ckpt{i}_" + "".join(c if c.isalnum() else "_" for c in label)
            task = args.env_task or trained_env_task(Path(ckpt))
            res = evaluate(
                Path(ckpt),
                out / name,
                args.n_episodes,
                args.device,
                env,
                flags,
                task,
                args.eval_batch_size,
                profiled=True,
            )
            rows.append(
                {
                    "policy_path": ckpt,
                    "setting": label,
                    "flags": list(flags),
                    "episodes_per_task": args.n_episodes,
                    "env_task": task,
                    **res,
                }
            )
            print(f"{ckpt} {label}: {res['overall']:.0f} %", flush=True)
    lines = [
        f"Inference sweep, {args.n_episodes} episodes per task × 5 tasks, success in %.",
        "",
        "| checkpoint | setting | flags | task 1 | task 2 | task 3 | task 4 | task 5 | overall "
        "| median steps to success | episodes / min |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        tasks = " | ".join(f"{r['per_task'][str(t)]:.0f}" for t in range(1, 6))
        flags = " ".join(r["flags"]) or "(checkpoint's config)"
        steps = "–" if r["median_steps_to_success"] is None else f"{r['median_steps_to_success']:g}"
        lines.append(
            f"| `{r['policy_path']}` | {r['setting']} | `{flags}` | {tasks} | **{r['overall']:.1f}** "
            f"| {steps} | {r['episodes_per_min']:.1f} |"
        )
    write_text_atomic(out / "sweep.md", "\n".join(lines) + "\n")
    write_text_atomic(out / "sweep.json", json.dumps(rows, indent=1))
    print("\n".join(lines))
    return rows


if __name__ == "__main__":
    main()
