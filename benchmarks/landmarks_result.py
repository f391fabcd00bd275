"""A NEaR run's result file with its ``near_landmarks`` stage added: the distance's training over the run's
fixed NEaR (read from that lerobot-train run's own files) and its OGBench evaluations (the episodes.json of
each ``benchmarks.profiled_eval`` seed, pooled), as ``lerobot-near-release`` reads it for the model card.

    python -m benchmarks.landmarks_result \\
        --near_result=benchmarks/reports/cpu-1h/runs/near-step-id-epyc-bf16_cube-double-play_seed0.json \\
        --run_dir=<lerobot-train output_dir> --episodes=<eval 1>/episodes.json,<eval 2>/episodes.json \\
        --revision=<commit> --out=benchmarks/reports/cpu-1h/runs/near-landmarks_cube-double-play_seed0.json
"""

from __future__ import annotations

import argparse
import json
import re
from datetime import datetime
from pathlib import Path

LOG_STEP = re.compile(r"INFO (\d{4}-\d\d-\d\d \d\d:\d\d:\d\d) \S+ step:(\S+) ")  # its time and step


def pooled(evaluations: list[dict]) -> dict:
    """Per-task success over every evaluation's episodes (each has n_episodes_per_task per task)."""
    n = sum(e["n_episodes_per_task"] for e in evaluations)
    per_task = {
        t: sum(e["success_per_task"][t] * e["n_episodes_per_task"] for e in evaluations) / n
        for t in evaluations[0]["success_per_task"]
    }
    return {"episodes_per_task": n, "per_task": per_task, "overall": sum(per_task.values()) / len(per_task)}


def training_wall_s(log: str, steps: int) -> float:
    """Seconds of a ``steps``-step lerobot-train run from its log: from its first step line (LeRobot writes
    the step exactly below 1 000, as "12K" above) to its last, the final step's, scaled to all ``steps``."""
    lines = LOG_STEP.findall(log)
    (t0, s0), (t1, _) = lines[0], lines[-1]
    seconds = (datetime.fromisoformat(t1) - datetime.fromisoformat(t0)).total_seconds()
    return seconds * steps / (steps - int(s0))


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--near_result", required=True, help="the result file of the NEaR run held fixed")
    p.add_argument("--run_dir", required=True, help="the distance's lerobot-train output_dir")
    p.add_argument("--log", default=None, help="its lerobot-train log (default: <run_dir>/../<name>.log)")
    p.add_argument("--episodes", required=True, help="comma-separated episodes.json of each eval seed")
    p.add_argument("--revision", required=True, help="the commit the distance was trained from")
    p.add_argument("--machine", default="", help="the CPU it trained on, e.g. 'AMD EPYC (avx2, fma)'")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    run = Path(args.run_dir)
    train = json.loads((run / "checkpoints" / "last" / "pretrained_model" / "train_config.json").read_text())
    log = Path(args.log or run.parent / f"{run.name}.log").read_text(errors="replace")
    files = args.episodes.split(",")
    evaluations = [json.loads(Path(e).read_text()) for e in files]
    policy = train["policy"]
    flags = {k: policy[k] for k in ("near_weights_path", "distance_max_steps", "use_ema", "energy_grad")}
    near = Path(flags["near_weights_path"]).resolve()
    if near.is_relative_to(Path.cwd()):  # the card names the repo's own checkpoint as a user sees it
        flags["near_weights_path"] = str(near.relative_to(Path.cwd()))
    result = json.loads(Path(args.near_result).read_text())
    result["near_landmarks"] = {
        "final": pooled(evaluations),
        "evaluations": [
            {"episodes": f, "success": e["success"], "success_per_task": e["success_per_task"]}
            for f, e in zip(files, evaluations, strict=True)
        ],
        "steps": train["steps"],
        "seed": train["seed"],
        "train_wall_s": training_wall_s(log, train["steps"]),
        "use_amp": policy["use_amp"],  # the evaluations ran with the checkpoint's own setting
        "machine": args.machine,
        "revision": args.revision,
        "command": "lerobot-train --policy.type=near_landmarks "
        + " ".join(f"--policy.{k}={json.dumps(v) if not isinstance(v, str) else v}" for k, v in flags.items())
        + f" --dataset.repo_id={train['dataset']['repo_id']} --steps={train['steps']}"
        + f" --batch_size={train['batch_size']} --seed={train['seed']}",
    }
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps(result["near_landmarks"]["final"]))
    return result


if __name__ == "__main__":
    main()
