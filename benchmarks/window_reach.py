"""What the planning window shows NEaR in the data against what each task asks (issue 19's evidence).

NEaR is trained on goals inside its window (16 tokens x 8 steps = 120 env steps in the shipped configs): the
goal token is a state at most that far ahead. A task whose goal differs from its start in more objects than a
window of the data ever changes asks the energy for a window it has not seen. This counts both, with OGBench's
own success test per object group (``lerobot_near.envs.layout.success_radius``): for windows of the data of
each span, how many object groups end outside that radius of where they started; for each task, how many
groups of its start state are outside the radius of its goal.

    python -m benchmarks.window_reach --npz=/work/data/npz/cube-double-play-1000ep.npz --env=cube-double-v0 \
        --spans=120,240,480 --out=benchmarks/reports/cpu-1h/window_reach_cube-double-play.md

Reads the npz only (seconds) and builds the env once for the five task starts and goals.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from lerobot_near.core.atomic import write_text_atomic
from lerobot_near.datasets.npz_format import episode_bounds
from lerobot_near.envs.layout import distances_in_radii as moves
from lerobot_near.envs.layout import goal_object_groups
from lerobot_near.envs.names import resolve_task
from lerobot_near.envs.ogbench import describe, make_ogbench


def window_moves(
    observations: np.ndarray, terminals: np.ndarray, span: int, groups, every: int
) -> np.ndarray:
    """(N, G) moves between frame t and t + span, for t every ``every`` frames, never across episodes."""
    starts = [np.arange(s, e - span, every) for s, e in episode_bounds(terminals) if e - s > span]
    if not starts:
        raise ValueError(f"no episode is longer than the span {span}: pass shorter --spans")
    t = np.concatenate(starts)
    return moves(observations[t], observations[t + span], groups)


def task_moves(env_id: str, groups) -> list[tuple[str, np.ndarray]]:
    """(task name, (G,) moves from its start state to its goal) of the env's five tasks, reset with seed 0."""
    spec = describe(env_id)
    env = make_ogbench(resolve_task(env_id))
    try:
        rows = []
        for task_id, name in enumerate(spec.task_names, start=1):
            # OGBench jitters a task's start: seeded
            ob, info = env.reset(seed=0, options={"task_id": task_id})
            rows.append((name, moves(np.asarray(ob)[None], np.asarray(info["goal"])[None], groups)[0]))
        return rows
    finally:
        env.close()


def report(npz: Path, env_id: str, spans: list[int], every: int) -> str:
    spec = describe(env_id)
    groups = goal_object_groups(spec.state_names, ["objects"])
    with np.load(npz) as data:
        observations, terminals = data["observations"], data["terminals"]
    if observations.shape[1] != spec.obs_dim:
        raise ValueError(
            f"{npz} has {observations.shape[1]}-dim states, {env_id} {spec.obs_dim}: pass its own --env"
        )
    n_groups = len(groups)
    windows = {span: window_moves(observations, terminals, span, groups, every) for span in spans}
    shares = {
        span: [float(np.mean((m > 1).sum(1) >= k)) for k in range(n_groups + 1)]
        for span, m in windows.items()
    }
    tasks = task_moves(env_id, groups)
    lines = [
        f"# Window reach: {npz.name} against the tasks of {env_id}",
        "",
        f"Object groups ({n_groups}): {', '.join(g for g, _ in groups)}. A group has changed when it ends "
        "outside OGBench's success radius of where it started (`layout.success_radius`). Windows start every "
        f"{every} frames of every episode. Command: `python -m benchmarks.window_reach --npz={npz} "
        f"--env={env_id} --spans={','.join(map(str, spans))}`.",
        "",
        "Share of the data's windows in which at least k groups change (%):",
        "",
        "| span (env steps) | " + " | ".join(f"k ≥ {k}" for k in range(1, n_groups + 1)) + " |",
        "|---|" + "---|" * n_groups,
    ]
    for span in spans:
        lines.append(f"| {span} | " + " | ".join(f"{100 * s:.1f}" for s in shares[span][1:]) + " |")
    lines += [
        "",
        "Per task: the k groups its start has outside the success radius of its goal, the shortest of those "
        "moves (in radii), and the share of the data's windows in which at least k groups change (first "
        "number) and in which at least k groups each move at least that far (second number), in %:",
        "",
        "| task | groups to change | shortest move (radii) | "
        + " | ".join(f"windows of {s} steps" for s in spans)
        + " |",
        "|---|---|---|" + "---|" * len(spans),
    ]
    for i, (name, move) in enumerate(tasks, start=1):
        k = int((move > 1).sum())
        shortest = float(move[move > 1].min()) if k else 0.0
        cells = [
            f"{100 * shares[s][k]:.1f} / {100 * np.mean((windows[s] >= shortest).sum(1) >= k):.1f}"
            for s in spans
        ]
        lines.append(f"| {i} {name} | {k} | {shortest:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--npz", type=Path, required=True, help="a training npz (lerobot-near-collect --save_path)"
    )
    p.add_argument("--env", required=True, help="its OGBench env, e.g. cube-double-v0")
    p.add_argument("--spans", default="120,240,480", help="comma-separated window spans in env steps")
    p.add_argument("--every", type=int, default=4, help="a window starts every this many frames")
    p.add_argument("--out", type=Path, default=None, help="write the markdown here (default: print it)")
    args = p.parse_args(argv)
    spans = [int(s) for s in args.spans.split(",")]
    if not args.npz.exists():
        p.error(f"--npz={args.npz} does not exist; collect it with lerobot-near-collect --save_path=...")
    if any(s < 1 for s in spans) or args.every < 1:
        p.error("--spans and --every must be positive")
    text = report(args.npz, args.env, spans, args.every)
    if args.out is None:
        print(text)
    else:
        write_text_atomic(args.out, text)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
