"""lerobot-eval, unchanged, that also records each episode's env steps and where the evaluation's time goes.

    python -m benchmarks.profiled_eval --policy.path=pretrained/near-cube-single-play --env.type=ogbench \\
        --env.task=cube-single-v0 --env.render_goal=false --env.video=false --eval.n_episodes=50 \\
        --eval.batch_size=10 --eval.use_async_envs=false --output_dir=outputs/eval

LeRobot's ``eval_info.json`` keeps each episode's success but not its length (OGBench's reward is 1 only at
the success step, and the episode ends there). This runs LeRobot's own ``eval_main`` in this process with the
same flags, so the episodes, seeds and ``eval_info.json`` are lerobot-eval's. Only ``rollout`` is wrapped:
it reads each episode's first success step, and times the policy's ``select_action`` (planning and inverse
dynamics), the vector env's ``step`` (MuJoCo and OGBench), the policy's pre/postprocessors and the
render callback (the frames of LeRobot's 10 videos per task; blank ones with ``--env.video=false``).
``episodes.json`` beside ``eval_info.json`` holds the episodes, the median steps to success and the time
split (see `summarise`).
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

import lerobot.scripts.lerobot_eval as lerobot_eval

from lerobot_near.core.atomic import write_text_atomic


class _Timed:
    """Wraps a callable and adds its wall time to ``totals[key]``."""

    def __init__(self, fn, totals: dict, key: str):
        self.fn, self.totals, self.key = fn, totals, key

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.totals[self.key] += time.perf_counter() - start


class EpisodeRecorder:
    """Collects what ``rollout`` saw: one record per episode, and seconds in the policy and the env."""

    def __init__(self):
        self.episodes: list[dict] = []
        self.seconds = {key: 0.0 for key in ("select_action", "env_step", "processors", "render", "rollout")}
        self.env_steps = 0  # vector-env steps times envs: what the env stepped, finished envs included

    def wrap(self, rollout):
        def recorded_rollout(env, policy, *args, seeds=None, **kwargs):
            task_ids = list(env.get_attr("task_id"))
            env.step = _Timed(env.step, self.seconds, "env_step")
            policy.select_action = _Timed(policy.select_action, self.seconds, "select_action")
            for name in ("preprocessor", "postprocessor", "env_preprocessor", "env_postprocessor"):
                if name not in kwargs:
                    raise TypeError(f"LeRobot's eval_policy no longer passes rollout {name}= by keyword")
                kwargs[name] = _Timed(kwargs[name], self.seconds, "processors")
            if kwargs.get("render_callback") is not None:
                kwargs["render_callback"] = _Timed(kwargs["render_callback"], self.seconds, "render")
            start = time.perf_counter()
            try:
                data = rollout(env, policy, *args, seeds=seeds, **kwargs)
            finally:
                self.seconds["rollout"] += time.perf_counter() - start
                del policy.select_action, env.step  # the instance's timers: the classes' methods show again
            success, done = data["success"].bool(), data["done"].bool()
            self.env_steps += done.numel()
            for i in range(done.shape[0]):
                hits = success[i].nonzero()
                self.episodes.append(
                    {
                        "task_id": int(task_ids[i]),
                        "seed": None if seeds is None else int(seeds[i]),
                        "success": bool(len(hits)),
                        # 1-based: the step whose transition reached the goal
                        "steps_to_success": int(hits[0]) + 1 if len(hits) else None,
                        "steps": int(done[i].nonzero()[0]) + 1 if done[i].any() else done.shape[1],
                    }
                )
            return data

        return recorded_rollout


def success_rates(by_task: dict) -> dict[str, float]:
    """Success in % of each group of episodes, keyed by the group's name as a string."""
    return {str(t): 100 * sum(e["success"] for e in eps) / len(eps) for t, eps in by_task.items()}


def summarise(recorder: EpisodeRecorder, n_episodes: int, eval_s: float) -> dict:
    """Median steps to success (per task and overall), episodes per minute, and the time split.

    lerobot-eval runs whole batches, so a task's last batch may hold more episodes than it counts; only the
    first ``n_episodes`` of each task are kept, as LeRobot keeps them."""
    by_task: dict[int, list[dict]] = {}
    for ep in recorder.episodes:
        by_task.setdefault(ep["task_id"], []).append(ep)
    kept = {t: eps[:n_episodes] for t, eps in sorted(by_task.items())}

    def median_steps(eps):
        steps = [e["steps_to_success"] for e in eps if e["success"]]
        return statistics.median(steps) if steps else None

    every = [e for eps in kept.values() for e in eps]
    seconds = dict(recorder.seconds)
    parts = ("select_action", "env_step", "processors", "render")
    seconds["other"] = seconds["rollout"] - sum(seconds[k] for k in parts)
    return {
        "n_episodes_per_task": n_episodes,
        "median_steps_to_success": median_steps(every),
        "median_steps_to_success_per_task": {str(t): median_steps(eps) for t, eps in kept.items()},
        "success": success_rates({"overall": every})["overall"],
        "success_per_task": success_rates(kept),
        "eval_s": eval_s,
        "episodes_per_min": 60 * len(every) / eval_s if eval_s else None,
        "env_steps": recorder.env_steps,
        "seconds": seconds,
        "episodes": every,
    }


def _flag(argv: list[str], name: str) -> str | None:
    for a in argv:
        if a.startswith(f"--{name}="):
            return a.split("=", 1)[1]
    return None


def main(argv: list[str] | None = None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    output_dir, n_episodes = _flag(argv, "output_dir"), _flag(argv, "eval.n_episodes")
    if output_dir is None or n_episodes is None:
        raise SystemExit(
            "benchmarks.profiled_eval needs --output_dir=<folder> and --eval.n_episodes=<n> "
            "(it writes episodes.json beside lerobot-eval's eval_info.json)."
        )
    recorder = EpisodeRecorder()
    original = lerobot_eval.rollout
    lerobot_eval.rollout = recorder.wrap(original)
    sys.argv = ["lerobot-eval", *argv]
    try:
        lerobot_eval.main()
    finally:
        lerobot_eval.rollout = original
    # lerobot-eval's own clock: from the first task's episodes to the last (the policy's load is not in it)
    eval_s = json.loads((Path(output_dir) / "eval_info.json").read_text())["overall"]["eval_s"]
    summary = summarise(recorder, int(n_episodes), eval_s)
    write_text_atomic(Path(output_dir) / "episodes.json", json.dumps(summary, indent=1) + "\n")
    return summary


if __name__ == "__main__":
    main()
